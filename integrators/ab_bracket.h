/* Anderson-Bjorck bracketing on a dense output, shared by native_loop.c and
 * async_dac.c (inserted in place of the #include by the Python builders, so
 * the build hash covers it).  The including file defines before this point:
 *   Ind                                  the indicator being refined
 *   double ind_value(Ind *, double th)   its shifted value at theta
 *   int crossed(Ind *, double v)         whether that value is past zero
 * Mirrors integrators/rootfind.py: regula falsi with the Anderson-Bjorck
 * weight, trial points kept xtol/2 inside the bracket (SUNDIALS does the
 * same), and a bisection after three poor shrinks.
 */
static void bracket(Ind *I, double a, double b, double fa, double fb, double xtol,
                    double *lo, double *hi, long long *iters) {
  int last = 0, force = 0, slow = 0;
  long long it = 0;
  while (b - a > xtol && it < 200) {
    it++;
    double width = b - a, x, fx, w;
    if (force || fb == fa) x = 0.5 * (a + b);
    else x = b - fb * (b - a) / (fb - fa);
    double margin = fmin(0.5 * xtol, 0.25 * width);
    if (x < a + margin) x = a + margin;
    if (x > b - margin) x = b - margin;
    fx = ind_value(I, x);
    if (crossed(I, fx)) {
      if (last == -1) { w = fb != 0 ? 1.0 - fx / fb : 0.5; fa *= w > 0 ? w : 0.5; }
      b = x; fb = fx; last = -1;
    } else {
      if (last == 1) { w = fa != 0 ? 1.0 - fx / fa : 0.5; fb *= w > 0 ? w : 0.5; }
      a = x; fa = fx; last = 1;
    }
    slow = (b - a) > 0.5 * width ? slow + 1 : 0;
    force = slow >= 3;
    if (force) slow = 0;
  }
  *lo = a; *hi = b; *iters = it;
}
