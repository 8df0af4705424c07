/*
 * One block of the interior point's Schur complement for an LMI written as a sum of
 * symmetrised Kronecker terms, sym(L X R') = L X R' + R X' L'.
 *
 * For two variables X_t (p_t x q_t) and X_u and the Nesterov-Todd scaling V of the LMI,
 *
 *   <sym(L_t E R_t'), V sym(L_u F R_u') V> = 2 (W1[j,s] W2[i,r] + W3[j,r] W4[i,s])
 *
 * for E = e_i e_j', F = e_r e_s', with W1 = R_t'V R_u, W2 = L_t'V L_u, W3 = R_t'V L_u and
 * W4 = L_t'V R_u (designer/structured_kkt.py derives it).  A symmetric variable's basis
 * matrix e_a e_b' + e_b e_a' is two such E, so each entry has up to two orientations.
 *
 * Why C: every entry needs eight products of gathered numbers from small, cache-resident
 * matrices; numpy's gather-then-multiply passes are memory-bound and were measured several
 * times slower than one fused loop.  No allocation; the caller owns every array.
 */
#include <stddef.h>

typedef struct {
    long count;       /* entries of the variable */
    const int *i1;    /* first orientation: row and column of E */
    const int *j1;
    const int *i2;    /* second orientation (symmetric variables), weight w2 in {0, 1} */
    const int *j2;
    const double *w2; /* NULL for a general matrix variable */
} exo_var;

static inline double entry(const double *W1r, const double *W2r, const double *W3r,
                           const double *W4r, int r, int s)
{
    return W1r[s] * W2r[r] + W3r[r] * W4r[s];
}

/*
 * H[e*ldh + f] += 2 * sum over orientations, for e < t->count and f < u->count; with
 * lower_only, only f <= e (the diagonal block of one variable, whose upper half the
 * Cholesky factorisation never reads).
 */
void exo_kron_pair(const exo_var *t, const exo_var *u,
                   const double *W1, long ld1, const double *W2, long ld2,
                   const double *W3, long ld3, const double *W4, long ld4,
                   int lower_only, double *H, long ldh)
{
    for (long e = 0; e < t->count; ++e) {
        const int no = (t->w2 != NULL && t->w2[e] != 0.0) ? 2 : 1;
        const long fend = lower_only ? e + 1 : u->count;
        double *Hrow = H + e * ldh;
        for (int o = 0; o < no; ++o) {
            const int i = o ? t->i2[e] : t->i1[e];
            const int j = o ? t->j2[e] : t->j1[e];
            const double *W1r = W1 + (long)j * ld1, *W3r = W3 + (long)j * ld3;
            const double *W2r = W2 + (long)i * ld2, *W4r = W4 + (long)i * ld4;
            if (u->w2 == NULL) {
                for (long f = 0; f < fend; ++f)
                    Hrow[f] += 2.0 * entry(W1r, W2r, W3r, W4r, u->i1[f], u->j1[f]);
            } else {
                for (long f = 0; f < fend; ++f) {
                    double v = entry(W1r, W2r, W3r, W4r, u->i1[f], u->j1[f]);
                    if (u->w2[f] != 0.0)
                        v += entry(W1r, W2r, W3r, W4r, u->i2[f], u->j2[f]);
                    Hrow[f] += 2.0 * v;
                }
            }
        }
    }
}
