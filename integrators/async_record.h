/* The asynchronous kernel's result arrays (async_dac.c includes it after defining
 * Sim): capacity growth without size_t wrap-around, room for one more jump
 * (every allocation checked), the ascending order of the agents fired together,
 * and the grid samples.
 */
static int grow(void **p, size_t row, long long cap) {
  if (cap < 0 || (size_t)cap > (SIZE_MAX - 1) / row) return -1; /* would wrap around size_t */
  void *q = realloc(*p, row * (size_t)cap + 1);
  if (!q) return -1;
  *p = q;
  return 0;
}

static int cmp_ll(const void *a, const void *b) {
  long long x = *(const long long *)a, y = *(const long long *)b;
  return (x > y) - (x < y);
}

/* Would tables of ``jumps`` and ``fired`` bytes exceed the memory budget? */
static int over_budget(const Sim *S, double jumps, double fired) {
  return jumps + fired + S->mem_samples > S->s->max_memory;
}

/* Room in the result for one more jump firing ``nf`` agents; -1 on no memory, -2 over the budget. */
static int reserve_jump(Sim *S, long long nf) {
  AResult *r = S->r;
  long long n = r->n_jumps;
  if (n + 1 > r->cap_jumps) {
    double row = 2.0 * sizeof(double) + 2.0 * sizeof(long long);
    long long nc = next_cap(r->cap_jumps, n + 1, row);
    if (over_budget(S, row * (double)nc, S->mem_fired)) return -2;
    S->mem_jumps = row * (double)nc;
    if (grow((void **)&r->jt, sizeof(double), nc) || grow((void **)&r->jbracket, sizeof(double), nc) ||
        grow((void **)&r->jstart, sizeof(long long), nc) || grow((void **)&r->jcount, sizeof(long long), nc))
      return -1;
    r->cap_jumps = nc;
  }
  if (r->n_fired + nf > r->cap_fired) {
    double row = sizeof(long long) + (S->s->record_states ? 2.0 * sizeof(double) : 0.0);
    long long nc = next_cap(r->cap_fired, r->n_fired + nf, row);
    if (over_budget(S, S->mem_jumps, row * (double)nc)) return -2;
    S->mem_fired = row * (double)nc;
    if (grow((void **)&r->fired, sizeof(long long), nc)) return -1;
    if (S->s->record_states && (grow((void **)&r->jf, sizeof(double), nc) || grow((void **)&r->jxh, sizeof(double), nc)))
      return -1;
    r->cap_fired = nc;
  }
  return 0;
}

/* Grid samples k * sample_dt before ``tk``, the time of the next action: every
 * agent's current step covers [t0_i, key_i] with t0_i <= (last action) and
 * key_i >= tk, so each state there comes from its own dense output.  A grid
 * time on a jump is taken after it (as the global loop does).  -1 on no memory,
 * -2 over the memory budget. */
static int sample_until(Sim *S, double tk) {
  AResult *r = S->r;
  double dt = S->s->sample_dt;
  long long gxs = S->M->gx_size;
  if (dt <= 0) return 0;
  for (;;) {
    double ts = S->next_sample * dt;
    if (ts >= tk) return 0;
    if (ts >= S->M->phase_start[0]) {
      long long n = r->n_samples;
      if (n + 1 > r->cap_samples) {
        long long nc = next_cap(r->cap_samples, n + 1, sizeof(double) * (2.0 + gxs));
        /* The grid's length is known: reserve no row past it. */
        long long rows = (long long)(S->M->tev[S->M->n_tev - 1] / dt) + 2;
        if (nc > rows && rows >= n + 1) nc = rows;
        double bytes = (sizeof(double) + sizeof(long long) + sizeof(double) * gxs) * (double)nc;
        if (S->mem_jumps + S->mem_fired + bytes > S->s->max_memory) return -2;
        S->mem_samples = bytes;
        if (grow((void **)&r->st, sizeof(double), nc) || grow((void **)&r->sj, sizeof(long long), nc) ||
            grow((void **)&r->sx, sizeof(double) * gxs, nc))
          return -1;
        r->cap_samples = nc;
      }
      r->st[n] = ts;
      r->sj[n] = r->n_jumps;
      export_state(S, ts, r->sx + n * gxs, NULL, 0);
      r->n_samples = n + 1;
    }
    S->next_sample++;
  }
}
