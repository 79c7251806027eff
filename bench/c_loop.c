/* The lower bound for a master on one FMU: a C loop of fmi2SetReal, fmi2DoStep, fmi2GetReal
 * on an instance Python set up (bench/native_loop.py builds this file with gcc). */
#include <stddef.h>
#include <stdint.h>
#include <time.h>

typedef int (*setT)(void *, const unsigned *, size_t, const double *);
typedef int (*getT)(void *, const unsigned *, size_t, double *);
typedef int (*stepT)(void *, double, double, int);

/* seconds of wall time for n steps of h from t0; -1 on a status above Warning */
double c_loop(void *comp, void *set, void *dostep, void *get, const unsigned *vin, size_t nin,
              const double *u, const unsigned *vout, size_t nout, double *y, int64_t n,
              double h)
{
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (int64_t k = 0; k < n; k++) {
        if (((setT)set)(comp, vin, nin, u) > 1 || ((stepT)dostep)(comp, k * h, h, 1) > 1 ||
            ((getT)get)(comp, vout, nout, y) > 1)
            return -1.0;
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    return (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec);
}
