/* Termination codes and setting ranges of the C loops: the one definition in
 * C, shared by native_loop.c and async_dac.c (inserted in place of the
 * #include by the Python builders, so the build hash covers it).  The same
 * numbers are etdac.integrators.codes.LoopCode and STORM_EVENTS_MAX in
 * Python; tests/test_reentrant.py checks that this file and that module agree.
 */
#define LOOP_REFUSED -1       /* settings outside their range: nothing ran */
#define LOOP_T_FINAL 0        /* reached t_final */
#define LOOP_STORM 1          /* event storm */
#define LOOP_UNDERFLOW 2      /* step size underflow */
#define LOOP_MAX_STEPS 3      /* step budget exhausted */
#define LOOP_NO_MEMORY 4      /* malloc/realloc failed */
#define LOOP_MEMORY_BUDGET 5  /* the result tables would exceed max_memory */
#define LOOP_INTERRUPTED 6    /* stopped by the callback (a signal) */
#define LOOP_FUNCTION_FAILED 7 /* a generated function returned non-zero */
#define STORM_EVENTS_MAX 1000000 /* storm_events sizes a ring buffer of storm_events + 2 doubles */
