/* The indexed min-heap of the asynchronous kernel (async_dac.c includes it after
 * defining Sim): every agent's next action, ordered by (time, kind, agent), so
 * that equal times resolve guards before switches before step ends and lower
 * agents first -- a fixed order, which makes runs reproducible bit for bit.
 */
/* ---- indexed min-heap on (key, kind, agent) -------------------------------- */
static int less(Sim *S, long long a, long long b) {
  if (S->key[a] != S->key[b]) return S->key[a] < S->key[b];
  if (S->kind[a] != S->kind[b]) return S->kind[a] < S->kind[b];
  return a < b;
}

static void hswap(Sim *S, long long p, long long q) {
  long long a = S->heap[p], b = S->heap[q];
  S->heap[p] = b; S->heap[q] = a; S->pos[b] = p; S->pos[a] = q;
}

static void sift_up(Sim *S, long long p) {
  while (p > 0) {
    long long par = (p - 1) / 2;
    if (!less(S, S->heap[p], S->heap[par])) break;
    hswap(S, p, par); p = par;
  }
}

static void sift_down(Sim *S, long long p) {
  for (;;) {
    long long l = 2 * p + 1, r = l + 1, m = p;
    if (l < S->n && less(S, S->heap[l], S->heap[m])) m = l;
    if (r < S->n && less(S, S->heap[r], S->heap[m])) m = r;
    if (m == p) break;
    hswap(S, p, m); p = m;
  }
}

static void heap_update(Sim *S, long long a) { sift_up(S, S->pos[a]); sift_down(S, S->pos[a]); }

/* Agents whose action is at or before thr (DFS over the heap). */
static long long heap_collect(Sim *S, double thr, long long *out) {
  long long nout = 0, top = 0;
  long long *stk = S->list; /* scratch stack */
  stk[top++] = 0;
  while (top) {
    long long p = stk[--top];
    if (p >= S->n) continue;
    long long a = S->heap[p];
    if (S->key[a] > thr) continue;
    out[nout++] = a;
    stk[top++] = 2 * p + 1;
    stk[top++] = 2 * p + 2;
  }
  return nout;
}
