/*
 * linear_ss_core.h -- the model of the project's linear state-space FMU (shared by the FMI 2 and FMI 3
 * wrappers, which include this file once).
 *
 *     x' = A x + B u,    y = C x + D u,    x(0) = x0
 *
 * The dimensions (LSS_N states, LSS_P inputs, LSS_Q outputs), the instantiation token and the value
 * references come from the generated header "linear_ss_config.h" (cosim/fmu/build.py writes it together
 * with the modelDescription.xml, so the two always agree).
 *
 * Co-Simulation step: exact for inputs held over the step (zero-order hold),
 *
 *     expm([[A, B], [0, 0]] h) = [[Phi, Gam], [0, I]],    x(t + h) = Phi x(t) + Gam u,
 *
 * with the matrix exponential computed here by scaling and squaring with a diagonal Pade approximant
 * (Higham, "The scaling and squaring method for the matrix exponential revisited", SIAM J. Matrix Anal.
 * Appl. 26(4), 2005: degree 3, 5, 7, 9 or 13 chosen from the 1-norm). Phi and Gam are cached per step
 * size and recomputed when A, B or h change, so a communication step of any size is exact and a fixed
 * step costs one (n x n) and one (n x p) matrix-vector product.
 *
 * Matrices are stored row-major: A[i*LSS_N + j] is A[i+1, j+1] of the modelDescription.
 */
#ifndef LINEAR_SS_CORE_H
#define LINEAR_SS_CORE_H

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "linear_ss_config.h"

#if LSS_N < 1 || LSS_P < 1 || LSS_Q < 1
#error "linear_ss needs n >= 1, p >= 1 and q >= 1"
#endif

/* Dimensions used by the code below, DN, DP, DQ, DM (DM = DN + DP, the size of the augmented matrix
   [[A, B], [0, 0]]), and the storage sizes LSS_CN, LSS_CP, LSS_CQ, LSS_CM.
   Fixed build: the compile-time LSS_N, LSS_P, LSS_Q.
   Structural build (LSS_STRUCTURAL, `cosim fmu build --fmi 3 --arrays`): the structural parameters
   n, m, r of the instance (d->n, d->p, d->q; every function below has its lss_data in `d`), stored in
   arrays of capacity LSS_CAP; LSS_N, LSS_P, LSS_Q are then the structural parameters' start values. */
#ifdef LSS_STRUCTURAL
#if LSS_N > LSS_CAP || LSS_P > LSS_CAP || LSS_Q > LSS_CAP
#error "linear_ss: the default dimensions exceed LSS_CAP"
#endif
#define LSS_CN LSS_CAP
#define LSS_CP LSS_CAP
#define LSS_CQ LSS_CAP
#define DN (d->n)
#define DP (d->p)
#define DQ (d->q)
#else
#define LSS_CN LSS_N
#define LSS_CP LSS_P
#define LSS_CQ LSS_Q
#define DN LSS_N
#define DP LSS_P
#define DQ LSS_Q
#endif
#define LSS_CM (LSS_CN + LSS_CP)
#define DM (DN + DP)

/* Everything that makes up the FMU state (copied by get/set FMU state). */
typedef struct {
#ifdef LSS_STRUCTURAL
    int n, p, q; /* the structural parameters n, m, r */
#endif
    double A[LSS_CN * LSS_CN];
    double B[LSS_CN * LSS_CP];
    double C[LSS_CQ * LSS_CN];
    double D[LSS_CQ * LSS_CP];
    double x0[LSS_CN];
    double u[LSS_CP];
    double x[LSS_CN];
    double time;
    /* ZOH cache */
    double h_cached;
    int cache_valid;
    double Phi[LSS_CN * LSS_CN];
    double Gam[LSS_CN * LSS_CP];
} lss_data;

/* Scratch memory for the matrix exponential (kept in the instance: no allocation while stepping). */
typedef struct {
    double M[LSS_CM * LSS_CM];
    double A2[LSS_CM * LSS_CM];
    double A4[LSS_CM * LSS_CM];
    double A6[LSS_CM * LSS_CM];
    double U[LSS_CM * LSS_CM];
    double V[LSS_CM * LSS_CM];
    double T[LSS_CM * LSS_CM];
    double E[LSS_CM * LSS_CM];
    int piv[LSS_CM];
    double y[LSS_CQ];  /* output buffer */
    double dx[LSS_CN]; /* derivative buffer */
    double xn[LSS_CN]; /* next state buffer */
} lss_work;

static void lss_defaults(lss_data *d) {
    int i;
#ifdef LSS_STRUCTURAL
    int n = d->n, p = d->p, q = d->q; /* the dimensions survive a reset of the values */
    memset(d, 0, sizeof(*d));
    d->n = n; d->p = p; d->q = q;
#else
    memset(d, 0, sizeof(*d));
#endif
    /* C defaults to the first q rows of the identity (y = x when q = n); everything else is zero. */
    for (i = 0; i < DQ && i < DN; i++) d->C[i * DN + i] = 1.0;
    d->cache_valid = 0;
}

static void lss_outputs(const lss_data *d, double *y) {
    int i, j;
    for (i = 0; i < DQ; i++) {
        double s = 0.0;
        for (j = 0; j < DN; j++) s += d->C[i * DN + j] * d->x[j];
        for (j = 0; j < DP; j++) s += d->D[i * DP + j] * d->u[j];
        y[i] = s;
    }
}

static void lss_derivatives(const lss_data *d, double *dx) {
    int i, j;
    for (i = 0; i < DN; i++) {
        double s = 0.0;
        for (j = 0; j < DN; j++) s += d->A[i * DN + j] * d->x[j];
        for (j = 0; j < DP; j++) s += d->B[i * DP + j] * d->u[j];
        dx[i] = s;
    }
}

/* ---- dense linear algebra on m x m row-major matrices ---------------------------------------------- */

static void lss_mm(int m, const double *a, const double *b, double *c) {
    int i, j, k;
    for (i = 0; i < m; i++) {
        for (j = 0; j < m; j++) {
            double s = 0.0;
            for (k = 0; k < m; k++) s += a[i * m + k] * b[k * m + j];
            c[i * m + j] = s;
        }
    }
}

static double lss_norm1(int m, const double *a) {
    int i, j;
    double best = 0.0;
    for (j = 0; j < m; j++) {
        double s = 0.0;
        for (i = 0; i < m; i++) s += fabs(a[i * m + j]);
        if (s > best || s != s) best = s;
    }
    return best;
}

/* Solve Q X = P in place (Q overwritten by its LU factors, P by X); partial pivoting. 0 ok, -1 singular. */
static int lss_solve(int m, double *q, double *p, int *piv) {
    int i, j, k;
    for (k = 0; k < m; k++) {
        int r = k;
        double best = fabs(q[k * m + k]);
        for (i = k + 1; i < m; i++) {
            double v = fabs(q[i * m + k]);
            if (v > best) { best = v; r = i; }
        }
        if (!(best > 0.0)) return -1;
        piv[k] = r;
        if (r != k) {
            for (j = 0; j < m; j++) {
                double t = q[k * m + j]; q[k * m + j] = q[r * m + j]; q[r * m + j] = t;
                t = p[k * m + j]; p[k * m + j] = p[r * m + j]; p[r * m + j] = t;
            }
        }
        for (i = k + 1; i < m; i++) {
            double f = q[i * m + k] / q[k * m + k];
            q[i * m + k] = f;
            for (j = k + 1; j < m; j++) q[i * m + j] -= f * q[k * m + j];
            for (j = 0; j < m; j++) p[i * m + j] -= f * p[k * m + j];
        }
    }
    for (k = m - 1; k >= 0; k--) {
        for (j = 0; j < m; j++) {
            double s = p[k * m + j];
            for (i = k + 1; i < m; i++) s -= q[k * m + i] * p[i * m + j];
            p[k * m + j] = s / q[k * m + k];
        }
    }
    return 0;
}

/* E = expm(Min), m x m. Scaling and squaring with Pade [deg/deg] (Higham 2005). 0 ok, -1 failure. */
static int lss_expm(int m, const double *Min, double *E, lss_work *w) {
    static const double th[5] = {1.495585217958292e-2, 2.539398330063230e-1, 9.504178996162932e-1,
                                 2.097847961257068e0, 5.371920351148152e0};
    static const double b3[4] = {120.0, 60.0, 12.0, 1.0};
    static const double b5[6] = {30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0};
    static const double b7[8] = {17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0};
    static const double b9[10] = {17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0,
                                  2162160.0, 110880.0, 3960.0, 90.0, 1.0};
    static const double b13[14] = {64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
                                   1187353796428800.0, 129060195264000.0, 10559470521600.0,
                                   670442572800.0, 33522128640.0, 1323241920.0, 40840800.0, 960960.0,
                                   16380.0, 182.0, 1.0};
    double *A = w->M, *A2 = w->A2, *A4 = w->A4, *A6 = w->A6, *U = w->U, *V = w->V, *T = w->T;
    const int mm = m * m;
    int i, k, s = 0, deg;
    double nrm;

    memcpy(A, Min, sizeof(double) * (size_t)mm);
    nrm = lss_norm1(m, A);
    if (!isfinite(nrm)) return -1;
    if (nrm <= th[0]) deg = 3;
    else if (nrm <= th[1]) deg = 5;
    else if (nrm <= th[2]) deg = 7;
    else if (nrm <= th[3]) deg = 9;
    else {
        deg = 13;
        s = (int)ceil(log2(nrm / th[4]));
        if (s < 0) s = 0;
        if (s > 0) for (i = 0; i < mm; i++) A[i] = ldexp(A[i], -s);
    }

    lss_mm(m, A, A, A2);
    if (deg == 13) {
        lss_mm(m, A2, A2, A4);
        lss_mm(m, A4, A2, A6);
        for (i = 0; i < mm; i++) T[i] = b13[13] * A6[i] + b13[11] * A4[i] + b13[9] * A2[i];
        lss_mm(m, A6, T, U); /* U temporarily holds A6 * (b13 A6 + b11 A4 + b9 A2) */
        for (i = 0; i < mm; i++) T[i] = U[i] + b13[7] * A6[i] + b13[5] * A4[i] + b13[3] * A2[i];
        for (k = 0; k < m; k++) T[k * m + k] += b13[1];
        lss_mm(m, A, T, U);
        for (i = 0; i < mm; i++) T[i] = b13[12] * A6[i] + b13[10] * A4[i] + b13[8] * A2[i];
        lss_mm(m, A6, T, V);
        for (i = 0; i < mm; i++) V[i] += b13[6] * A6[i] + b13[4] * A4[i] + b13[2] * A2[i];
        for (k = 0; k < m; k++) V[k * m + k] += b13[0];
    } else {
        const double *b = deg == 3 ? b3 : deg == 5 ? b5 : deg == 7 ? b7 : b9;
        /* powers: A2, A4 = A2^2, A6 = A4 A2, A8 (in E as scratch) = A6 A2 */
        double *A8 = E;
        if (deg >= 5) lss_mm(m, A2, A2, A4);
        if (deg >= 7) lss_mm(m, A4, A2, A6);
        if (deg >= 9) lss_mm(m, A6, A2, A8);
        for (i = 0; i < mm; i++) {
            double odd = b[3] * A2[i], even = b[2] * A2[i];
            if (deg >= 5) { odd += b[5] * A4[i]; even += b[4] * A4[i]; }
            if (deg >= 7) { odd += b[7] * A6[i]; even += b[6] * A6[i]; }
            if (deg >= 9) { odd += b[9] * A8[i]; even += b[8] * A8[i]; }
            T[i] = odd;
            V[i] = even;
        }
        for (k = 0; k < m; k++) { T[k * m + k] += b[1]; V[k * m + k] += b[0]; }
        lss_mm(m, A, T, U);
    }
    /* (V - U) E = (V + U) */
    for (i = 0; i < mm; i++) {
        double u = U[i], v = V[i];
        T[i] = v - u;
        E[i] = v + u;
    }
    if (lss_solve(m, T, E, w->piv) != 0) return -1;
    for (k = 0; k < s; k++) {
        lss_mm(m, E, E, T);
        memcpy(E, T, sizeof(double) * (size_t)mm);
    }
    for (i = 0; i < mm; i++) if (!isfinite(E[i])) return -1;
    return 0;
}

/* Phi, Gam for step h from expm([[A, B], [0, 0]] h). */
static int lss_discretize(lss_data *d, lss_work *w, double h) {
    int i, j;
    double *Maug = w->V; /* V is free before lss_expm copies its input */
    double *E = w->E;
    const int m = DM;
    memset(Maug, 0, sizeof(double) * m * m);
    for (i = 0; i < DN; i++) {
        for (j = 0; j < DN; j++) Maug[i * m + j] = d->A[i * DN + j] * h;
        for (j = 0; j < DP; j++) Maug[i * m + DN + j] = d->B[i * DP + j] * h;
    }
    /* lss_expm copies Maug into w->M first, so aliasing w->V is safe */
    if (lss_expm(m, Maug, E, w) != 0) { d->cache_valid = 0; return -1; }
    for (i = 0; i < DN; i++) {
        for (j = 0; j < DN; j++) d->Phi[i * DN + j] = E[i * m + j];
        for (j = 0; j < DP; j++) d->Gam[i * DP + j] = E[i * m + DN + j];
    }
    d->h_cached = h;
    d->cache_valid = 1;
    return 0;
}

/* Advance the state by h with u held. 0 ok, -1 when the exponential failed (non-finite A, B or h). */
static int lss_step(lss_data *d, lss_work *w, double h) {
    int i, j;
    if (h == 0.0) return 0;
    if (!d->cache_valid || d->h_cached != h) {
        if (lss_discretize(d, w, h) != 0) return -1;
    }
    for (i = 0; i < DN; i++) {
        double s = 0.0;
        for (j = 0; j < DN; j++) s += d->Phi[i * DN + j] * d->x[j];
        for (j = 0; j < DP; j++) s += d->Gam[i * DP + j] * d->u[j];
        w->xn[i] = s;
    }
    memcpy(d->x, w->xn, sizeof(d->x));
    return 0;
}

/* Partial derivative of an unknown (der(x)_i, y_i or x_i) with respect to a known (x_j or u_j).
   Kinds: 'd' = der(x), 'y' = output, 'x' = state, 'u' = input. */
static double lss_partial(const lss_data *d, char unk, int i, char kn, int j) {
    if (unk == 'd' && kn == 'x') return d->A[i * DN + j];
    if (unk == 'd' && kn == 'u') return d->B[i * DP + j];
    if (unk == 'y' && kn == 'x') return d->C[i * DN + j];
    if (unk == 'y' && kn == 'u') return d->D[i * DP + j];
    if (unk == kn && i == j) return 1.0;
    return 0.0;
}

#endif /* LINEAR_SS_CORE_H */
