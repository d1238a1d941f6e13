/* Growth of the result tables: the one capacity rule in C, shared by
 * native_loop.c and async_dac.c (inserted in place of the #include by the
 * Python builders, so the build hash covers it).
 *
 * Contract:
 *   next_cap(cap, need, row)  the capacity, in rows of ``row`` bytes, to grow a
 *                             table of capacity ``cap`` to hold ``need`` rows:
 *                             doubling (amortised O(1) appends); the first
 *                             reservation is at most about 1 MB (at least 16
 *                             rows), since 1024 rows of a 10^4-agent state
 *                             would be 1.2 GB at once and end a small run on
 *                             the memory budget; -1 when ``need`` cannot be
 *                             reached without overflowing long long.
 */
static long long next_cap(long long cap, long long need, double row) {
  long long first = row > 1024.0 ? (long long)((1 << 20) / row) : 1024;
  long long nc = cap ? cap : (first < 16 ? 16 : first);
  while (nc < need && nc <= LLONG_MAX / 2) nc *= 2;
  return nc < need ? -1 : nc;
}
