/* A primal-dual interior-point solver for the lifted NNARX problem of eq. (16), in C.
 *
 * Compiled on first use by tcu_lib.control.compiled (gcc, cached on disk) and called through ctypes. The
 * documentation of the method is the docstring of that module; the comments here name the equations.
 *
 * Problem (the lifted formulation of tcu_lib.control.ocp): decision variables U (2 x Np inputs), Y (Np
 * predicted outputs y_1..y_Np), slacks sp, sm (N each, the softened output entries of the terminal state):
 *
 *   min  wc * sum_{i=0}^{Np-1} [(y_i - r)^2 + lam (U[0,i] + U[1,i])] + rho * sum (sp + sm)
 *   s.t. Y[i] = eta(z_i)                      (eq. 6; z_i = [x_i; u_i] of eq. 7, a selection of data)
 *        Y[Np-N+j] - yeq[j] - sp[j] + sm[j] = 0,   j = 0..N-1   (terminal rows, eq. 16e softened)
 *        ulb <= U <= uub, sp, sm >= 0 (or fixed to 0 for the hard terminal equality)
 *
 * The dynamics rows are eliminated exactly: every iterate simulates Y from U (single shooting), so only the
 * N terminal rows remain as constraints. The Newton step of the barrier problem uses the exact Hessian of the
 * Lagrangian, condensed onto the free inputs by forward sensitivities S = dY/dU and the adjoints mu of the
 * dynamics rows (the lifted Newton method: the same step as a Newton step on the lifted problem with Y
 * eliminated). Dense linear algebra: at most 2 Np free inputs.
 *
 * eta(z) = yb + ys * (U0 . tanh(A z + c) + b0)       (eqs. 9-10, with the min-max scaling folded into A, c)
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* Short vectors of doubles (GCC/Clang vector extension) for the Hessian's kernel, the J' G J term of K and
 * K^-1 J': four with AVX (the compiled.py build adds -mavx2 where the CPU has it), else two (SSE2, every
 * x86-64; NEON on arm64). Each lane does one scalar sum's operations in its order, so the bytes do not
 * depend on the width. */
#ifdef __AVX__
typedef double vd __attribute__((vector_size(32)));
#else
typedef double vd __attribute__((vector_size(16)));
#endif
#define VL ((int)(sizeof(vd) / sizeof(double))) /* doubles per short vector */

typedef struct {
    int N, Np, nh, nz;          /* window, horizon, hidden units, nz = 3N + 2 */
    double *A, *c, *U0;         /* first layer (nh x nz, row-major), bias (nh), output weights (nh) */
    double b0, ys, yb, lam;     /* output bias, output scale and bias, energy weight lambda of eq. (14) */
    /* workspace */
    int nv, ld, ns;             /* free inputs, their count rounded up to 4 (the row stride of W, M), softened
                                 * terminal entries (0: hard) */
    int *col;                   /* col[2k+a]: index of U[a,k] among the free inputs, or -1 (fixed) */
    int *cmax;                  /* cmax[i]: free inputs with stage <= i (S[i] is zero beyond) */
    int *vk;                    /* vk[q]: position 2k+a in U of free input q */
    double *seq_y, *seq_u;      /* the data sequence of eq. (7): (N + Np) outputs and (N + Np) x 2 inputs */
    double *h, *gz, *S, *M, *Mc, *W, *L, *rhs, *tmp;
    double *Ut, *spt, *smt, *Yt;  /* trial point of the line search */
    double *mu;                 /* adjoints of the dynamics rows */
    double *dv, *dsp, *dsm, *dnu, *dzl, *dzu, *dzp, *dzm;
    double *zl, *zu, *zp, *zm, *nu, *grad, *yT, *r1, *cv, *dk;
    /* scratch of simulate (z) and of one Newton step */
    double *z, *w_cval, *w_D, *w_G, *w_e, *w_b2, *w_r2, *w_cnu, *w_ctrial, *w_spc, *w_smc, *w_T;
    double *w_X, *w_cj;         /* right-hand sides interleaved by lanes (chol_solve_many), J' G products */
    int *w_piv;
} Prob;

static void *xcalloc(size_t n, size_t s) { return calloc(n ? n : 1, s); }

/* The problem's arrays (one list for the allocation check and nip_free) into out; returns their count. */
#define MAX_ARRAYS 64
static size_t arrays(Prob *P, double **out[MAX_ARRAYS]) {
    double **list[] = {&P->A, &P->c, &P->U0, &P->seq_y, &P->seq_u, &P->h, &P->gz, &P->S, &P->M, &P->Mc, &P->W,
                       &P->L, &P->rhs, &P->tmp, &P->Ut, &P->spt, &P->smt, &P->Yt, &P->mu, &P->dv,
                       &P->dzl, &P->dzu, &P->zl, &P->zu, &P->grad, &P->dsp, &P->dsm, &P->dnu, &P->dzp,
                       &P->dzm, &P->zp, &P->zm, &P->nu, &P->yT, &P->r1, &P->cv, &P->dk, &P->z, &P->w_cval,
                       &P->w_D, &P->w_G,
                       &P->w_e, &P->w_b2, &P->w_r2, &P->w_cnu, &P->w_ctrial, &P->w_spc, &P->w_smc, &P->w_T,
                       &P->w_X, &P->w_cj};
    size_t n = sizeof(list) / sizeof(list[0]);
    for (size_t k = 0; k < n && k < MAX_ARRAYS; k++) out[k] = list[k];
    return n < MAX_ARRAYS ? n : MAX_ARRAYS;
}

static int allocated(Prob *P) {
    double **arrs[MAX_ARRAYS];
    size_t n = arrays(P, arrs);
    for (size_t k = 0; k < n; k++)
        if (!*arrs[k]) return 0;
    return P->col && P->cmax && P->vk && P->w_piv;
}

void nip_free(void *p);

void *nip_create(int N, int Np, int nh, const double *A, const double *c, const double *U0, double b0,
                 double ys, double yb, double lam) {
    Prob *P = (Prob *)xcalloc(1, sizeof(Prob));
    int nz = 3 * N + 2, nu = 2 * Np;
    P->N = N; P->Np = Np; P->nh = nh; P->nz = nz;
    P->b0 = b0; P->ys = ys; P->yb = yb; P->lam = lam;
    P->A = (double *)xcalloc((size_t)nh * nz, sizeof(double));
    P->c = (double *)xcalloc(nh, sizeof(double));
    P->U0 = (double *)xcalloc(nh, sizeof(double));
    P->col = (int *)xcalloc(nu, sizeof(int));
    P->cmax = (int *)xcalloc(Np, sizeof(int));
    P->vk = (int *)xcalloc(nu, sizeof(int));
    P->seq_y = (double *)xcalloc(N + Np, sizeof(double));
    P->seq_u = (double *)xcalloc(2 * (N + Np), sizeof(double));
    P->h = (double *)xcalloc((size_t)Np * nh, sizeof(double));
    P->gz = (double *)xcalloc((size_t)Np * nz, sizeof(double));
    P->S = (double *)xcalloc((size_t)Np * nu, sizeof(double));
    int nup = (nu + 3) & ~3;
    P->M = (double *)xcalloc((size_t)(nh + 1 > N ? nh + 1 : N) * nup, sizeof(double)); /* M_i, or K^-1 J' */
    P->Mc = (double *)xcalloc((size_t)(nh + 1) * nup, sizeof(double));
    P->W = (double *)xcalloc((size_t)nu * nup, sizeof(double));
    P->L = (double *)xcalloc((size_t)nu * nu, sizeof(double));
    P->rhs = (double *)xcalloc(nu, sizeof(double));
    P->tmp = (double *)xcalloc(nu + N, sizeof(double));
    P->Ut = (double *)xcalloc(nu, sizeof(double));
    P->spt = (double *)xcalloc(N, sizeof(double));
    P->smt = (double *)xcalloc(N, sizeof(double));
    P->Yt = (double *)xcalloc(Np, sizeof(double));
    P->mu = (double *)xcalloc(Np, sizeof(double));
    P->dv = (double *)xcalloc(nu, sizeof(double));
    P->dzl = (double *)xcalloc(nu, sizeof(double));
    P->dzu = (double *)xcalloc(nu, sizeof(double));
    P->zl = (double *)xcalloc(nu, sizeof(double));
    P->zu = (double *)xcalloc(nu, sizeof(double));
    P->grad = (double *)xcalloc(nu, sizeof(double));
    P->dsp = (double *)xcalloc(N, sizeof(double));
    P->dsm = (double *)xcalloc(N, sizeof(double));
    P->dnu = (double *)xcalloc(N, sizeof(double));
    P->dzp = (double *)xcalloc(N, sizeof(double));
    P->dzm = (double *)xcalloc(N, sizeof(double));
    P->zp = (double *)xcalloc(N, sizeof(double));
    P->zm = (double *)xcalloc(N, sizeof(double));
    P->nu = (double *)xcalloc(N, sizeof(double));
    P->yT = (double *)xcalloc(N, sizeof(double));
    P->r1 = (double *)xcalloc(nu, sizeof(double));
    P->cv = (double *)xcalloc(nu, sizeof(double));
    P->dk = (double *)xcalloc(nu, sizeof(double));
    P->z = (double *)xcalloc(nz, sizeof(double));
    double **work[] = {&P->w_cval, &P->w_D, &P->w_G, &P->w_e, &P->w_b2, &P->w_r2, &P->w_cnu, &P->w_ctrial,
                       &P->w_spc, &P->w_smc, &P->w_cj};
    for (size_t k = 0; k < sizeof(work) / sizeof(work[0]); k++)
        *work[k] = (double *)xcalloc(N, sizeof(double));
    P->w_T = (double *)xcalloc((size_t)N * N, sizeof(double));
    P->w_X = (double *)xcalloc((size_t)nu * VL, sizeof(double));
    P->w_piv = (int *)xcalloc(N, sizeof(int));
    if (!allocated(P)) {
        nip_free(P);
        return NULL;
    }
    memcpy(P->A, A, sizeof(double) * nh * nz);
    memcpy(P->c, c, sizeof(double) * nh);
    memcpy(P->U0, U0, sizeof(double) * nh);
    return P;
}

void nip_free(void *p) {
    Prob *P = (Prob *)p;
    if (!P) return;
    double **arrs[MAX_ARRAYS];
    size_t n = arrays(P, arrs);
    for (size_t k = 0; k < n; k++) free(*arrs[k]);
    free(P->col); free(P->cmax); free(P->vk); free(P->w_piv);
    free(P);
}

/* d eta / d z_i = ys (U0 .* (1 - h_i^2))' A into gz (row i), from the hidden layer h_i of the last
 * simulate. */
static void eta_gradient(Prob *P, int i) {
    int nh = P->nh, nz = P->nz;
    const double *hi = P->h + (size_t)i * nh;
    double *g = P->gz + (size_t)i * nz;
    for (int k = 0; k < nz; k++) g[k] = 0.0;
    for (int q = 0; q < nh; q++) {
        double wq = P->ys * P->U0[q] * (1.0 - hi[q] * hi[q]);
        const double *Aq = P->A + (size_t)q * nz;
        for (int k = 0; k < nz; k++) g[k] += wq * Aq[k];
    }
}

/* Y = eta along the horizon from the measured state x0 (3N) and the inputs U (2 Np, stage-major);
 * stores tanh(a_i) in h and d eta / d z_i in gz when `derivs`. Returns 0, or 1 on a non-finite output. */
static int simulate(Prob *P, const double *x0, const double *U, double *Y, int derivs) {
    int N = P->N, Np = P->Np, nh = P->nh, nz = P->nz;
    double *z = P->z;
    for (int m = 0; m < N; m++) {
        P->seq_y[m] = x0[3 * m];
        P->seq_u[2 * m] = x0[3 * m + 1];
        P->seq_u[2 * m + 1] = x0[3 * m + 2];
    }
    for (int i = 0; i < Np; i++) {
        /* z_i = [y, u_h, u_c at sequence positions i..i+N-1; u_i]  (eq. 7) */
        for (int j = 0; j < N; j++) {
            z[3 * j] = P->seq_y[i + j];
            z[3 * j + 1] = P->seq_u[2 * (i + j)];
            z[3 * j + 2] = P->seq_u[2 * (i + j) + 1];
        }
        z[3 * N] = U[2 * i];
        z[3 * N + 1] = U[2 * i + 1];
        double out = 0.0;
        double *hi = P->h + (size_t)i * nh;
        for (int q = 0; q < nh; q++) {
            const double *Aq = P->A + (size_t)q * nz;
            double a = P->c[q];
            for (int k = 0; k < nz; k++) a += Aq[k] * z[k];
            /* hidden layer, eq. (9) */
            hi[q] = tanh(a);
            out += P->U0[q] * hi[q];
        }
        /* output layer with the scaling, eq. (10) */
        double yi = P->yb + P->ys * (out + P->b0);
        if (!isfinite(yi)) return 1;
        Y[i] = yi;
        P->seq_y[N + i] = yi;
        P->seq_u[2 * (N + i)] = U[2 * i];
        P->seq_u[2 * (N + i) + 1] = U[2 * i + 1];
        if (derivs) eta_gradient(P, i);
    }
    return 0;
}

/* Objective of eq. (16a) with the l1 penalty. */
static double objective(const Prob *P, const double *x0, double r, double rho, double wc, const double *U,
                        const double *Y, const double *sp, const double *sm) {
    int N = P->N, Np = P->Np;
    double f = 0.0, y = x0[3 * N - 3];
    for (int i = 0; i < Np; i++) {
        double e = y - r;
        f += wc * (e * e + P->lam * (U[2 * i] + U[2 * i + 1]));
        y = Y[i];
    }
    double pen = 0.0;
    for (int j = 0; j < P->ns; j++) pen += sp[j] + sm[j];
    return f + rho * pen;
}

/* Forward sensitivities S[i] = dY[i]/dv (Np x nv, row i nonzero in its first cmax[i] columns). */
static void sensitivities(Prob *P) {
    int N = P->N, Np = P->Np, nz = P->nz, nv = P->nv;
    for (int i = 0; i < Np; i++) {
        double *Si = P->S + (size_t)i * nv;
        const double *g = P->gz + (size_t)i * nz;
        int ci = P->cmax[i];
        for (int q = 0; q < nv; q++) Si[q] = 0.0;
        for (int j = 0; j < N; j++) {
            int pos = i + j;
            if (pos < N) continue; /* measured data: no sensitivity */
            int k = pos - N;       /* Y[k], U[:, k] */
            const double *Sk = P->S + (size_t)k * nv;
            double gy = g[3 * j];
            for (int q = 0; q < P->cmax[k]; q++) Si[q] += gy * Sk[q];
            if (P->col[2 * k] >= 0) Si[P->col[2 * k]] += g[3 * j + 1];
            if (P->col[2 * k + 1] >= 0) Si[P->col[2 * k + 1]] += g[3 * j + 2];
        }
        if (P->col[2 * i] >= 0) Si[P->col[2 * i]] += g[3 * N];
        if (P->col[2 * i + 1] >= 0) Si[P->col[2 * i + 1]] += g[3 * N + 1];
        (void)ci;
    }
}

/* Adjoints of the dynamics rows for the Lagrangian f + nu' c (mu_i = dL/dY[i] through all later stages). */
static void adjoints(Prob *P, double r, double wc, const double *Y, const double *nu) {
    int N = P->N, Np = P->Np, nz = P->nz;
    for (int i = Np - 1; i >= 0; i--) {
        double m = 0.0;
        if (i <= Np - 2) m += 2.0 * wc * (Y[i] - r); /* Y[i] = y_{i+1} is in the stage cost for i+1 < Np */
        int j = i - (Np - N);
        if (j >= 0 && j < N) m += nu[j]; /* the terminal rows, soft or hard */
        for (int l = i + 1; l <= i + N && l < Np; l++)
            m += P->mu[l] * P->gz[(size_t)l * nz + 3 * (N + i - l)];
        P->mu[i] = m;
    }
}

/* Gradient of the objective in the free inputs: wc lam + sum_k 2 wc (Y[k] - r) S[k]. */
static void gradient(Prob *P, double r, double wc, const double *Y) {
    int nv = P->nv;
    for (int q = 0; q < nv; q++) P->grad[q] = wc * P->lam;
    for (int k = 0; k <= P->Np - 2; k++) {
        double e = 2.0 * wc * (Y[k] - r);
        const double *Sk = P->S + (size_t)k * nv;
        for (int q = 0; q < P->cmax[k]; q++) P->grad[q] += e * Sk[q];
    }
}

/* Exact Hessian of the Lagrangian in the free inputs (upper triangle of W, nv x nv, row stride ld):
 *   W = sum_i mu_i Z_i' (ys A' diag(U0 .* tanh''(a_i)) A) Z_i + 2 wc sum_{k<Np-1} S_k' S_k,
 * with Z_i = d z_i / d v and tanh'' = -2 tanh (1 - tanh^2). Stage by stage: the rows of M_i = A Z_i and,
 * for the tracking term, S_i, weighted (Mc) and multiplied into W once per stage, W[s][t] += sum_q Mc[q][s]
 * M[q][t] (the inner loops run over contiguous memory; the order of every sum is fixed here, so the result
 * does not depend on how the compiler vectorises). */
static void hessian(Prob *P, double wc) {
    int N = P->N, Np = P->Np, nh = P->nh, nz = P->nz, nv = P->nv, ld = P->ld;
    double *M = P->M, *Mc = P->Mc;
    const double *S = P->S;
    const int *col = P->col, *cmax = P->cmax;
    for (size_t q = 0; q < (size_t)nv * ld; q++) P->W[q] = 0.0;
    for (int i = 0; i < Np; i++) {
        int ci = cmax[i];
        if (ci == 0) continue;
        const double *hi = P->h + (size_t)i * nh;
        int rows = 0;
        if (P->mu[i] != 0.0) {
            for (int q = 0; q < nh; q++, rows++) {
                double *Mq = M + (size_t)rows * ld;
                const double *Aq = P->A + (size_t)q * nz;
                for (int t = 0; t < ci; t++) Mq[t] = 0.0;
                for (int j = 0; j < N; j++) {
                    int pos = i + j;
                    if (pos < N) continue;
                    int k = pos - N;
                    const double *Sk = S + (size_t)k * nv;
                    double a = Aq[3 * j];
                    for (int t = 0; t < cmax[k]; t++) Mq[t] += a * Sk[t];
                    if (col[2 * k] >= 0) Mq[col[2 * k]] += Aq[3 * j + 1];
                    if (col[2 * k + 1] >= 0) Mq[col[2 * k + 1]] += Aq[3 * j + 2];
                }
                if (col[2 * i] >= 0) Mq[col[2 * i]] += Aq[3 * N];
                if (col[2 * i + 1] >= 0) Mq[col[2 * i + 1]] += Aq[3 * N + 1];
                double coef = P->mu[i] * P->ys * P->U0[q] * (-2.0 * hi[q] * (1.0 - hi[q] * hi[q]));
                double *Mcq = Mc + (size_t)rows * ld;
                for (int t = 0; t < ci; t++) Mcq[t] = coef * Mq[t];
            }
        }
        if (i <= Np - 2) { /* (y_{i+1} - r)^2: 2 wc S_i' S_i */
            const double *Si = S + (size_t)i * nv;
            double *Mq = M + (size_t)rows * ld, *Mcq = Mc + (size_t)rows * ld;
            for (int t = 0; t < ci; t++) {
                Mq[t] = Si[t];
                Mcq[t] = 2.0 * wc * Si[t];
            }
            rows++;
        }
        /* W[s][t] += sum_q Mc[q][s] M[q][t] for t >= s, four rows s and four columns t at a time in
         * short vectors (sixteen doubles of accumulators in registers; entries left of the diagonal
         * are written too and never read). Every entry is still the sum over q in order, product then
         * sum (no fused multiply-add), so the result is the scalar loop's to the bit, with or without
         * AVX; per solve 13-16 % (SSE2) and 28-33 % (AVX2) less time than the 2 x 4 scalar version it
         * replaced (interleaved timing of the builds over bench_mpc's solves). With AVX, eight columns
         * (32 doubles of accumulators) while they last: 5-11 % less time in C again over bench_csolver's
         * 420 solves, the same bytes (2026-12-23). */
        int cp = (ci + 3) & ~3;
        for (int q = 0; q < rows; q++)
            for (int t = ci; t < cp; t++) M[(size_t)q * ld + t] = 0.0;
        for (int s = 0; s < ci; s += 4) {
            int sr[4];
            for (int v = 0; v < 4; v++) sr[v] = s + v < ci ? s + v : ci - 1;
            int t = s & ~3;
#ifdef __AVX__
            /* eight columns at a time while they last: eight independent sums in flight hide the latency
             * of the additions, which four alone do not (each entry's sum and its order are unchanged) */
            for (; t + 8 <= cp; t += 8) {
                vd a[4][2] = {{{0.0}}};
                for (int q = 0; q < rows; q++) {
                    const double *Mq = M + (size_t)q * ld + t, *Mcq = Mc + (size_t)q * ld;
                    vd m0, m1;
                    memcpy(&m0, Mq, sizeof m0);
                    memcpy(&m1, Mq + 4, sizeof m1);
                    for (int v = 0; v < 4; v++) {
                        double c = Mcq[sr[v]];
                        vd cc = {c, c, c, c};
                        a[v][0] += cc * m0;
                        a[v][1] += cc * m1;
                    }
                }
                for (int v = 0; v < 4 && s + v < ci; v++) {
                    double *Wv = P->W + (size_t)(s + v) * ld + t;
                    for (int u = 0; u < 4; u++) {
                        Wv[u] += a[v][0][u];
                        Wv[u + 4] += a[v][1][u];
                    }
                }
            }
#endif
            for (; t < cp; t += 4) {
#ifdef __AVX__
                vd a[4] = {{0.0}};
                for (int q = 0; q < rows; q++) {
                    const double *Mq = M + (size_t)q * ld + t, *Mcq = Mc + (size_t)q * ld;
                    vd m;
                    memcpy(&m, Mq, sizeof m);
                    for (int v = 0; v < 4; v++) {
                        double c = Mcq[sr[v]];
                        a[v] += (vd){c, c, c, c} * m;
                    }
                }
#else
                vd a[4][2] = {{{0.0}}};
                for (int q = 0; q < rows; q++) {
                    const double *Mq = M + (size_t)q * ld + t, *Mcq = Mc + (size_t)q * ld;
                    vd m0, m1;
                    memcpy(&m0, Mq, sizeof m0);
                    memcpy(&m1, Mq + 2, sizeof m1);
                    for (int v = 0; v < 4; v++) {
                        double c = Mcq[sr[v]];
                        a[v][0] += (vd){c, c} * m0;
                        a[v][1] += (vd){c, c} * m1;
                    }
                }
#endif
                for (int v = 0; v < 4 && s + v < ci; v++) {
                    double *Wv = P->W + (size_t)(s + v) * ld + t;
#ifdef __AVX__
                    for (int u = 0; u < 4; u++) Wv[u] += a[v][u];
#else
                    for (int u = 0; u < 4; u++) Wv[u] += a[v][u / 2][u % 2];
#endif
                }
            }
        }
    }
}

/* Cholesky factorisation K = L' L in place on the upper triangle (L upper; right-looking, row by row, so
 * every inner loop runs over contiguous memory). Returns 0 on success, 1 when K is not positive definite. */
static int cholesky(double *K, int n) {
    for (int s = 0; s < n; s++) {
        double *Ks = K + (size_t)s * n;
        double d = Ks[s];
        if (!(d > 0.0) || !isfinite(d)) return 1;
        d = sqrt(d);
        double inv = 1.0 / d;
        Ks[s] = d;
        for (int t = s + 1; t < n; t++) Ks[t] *= inv;
        for (int t = s + 1; t < n; t++) {
            double a = Ks[t];
            double *Kt = K + (size_t)t * n;
            for (int u = t; u < n; u++) Kt[u] -= a * Ks[u];
        }
    }
    return 0;
}

/* Solve L' L x = b in place (L from cholesky). */
static void chol_solve(const double *K, int n, double *b) {
    for (int s = 0; s < n; s++) { /* L' y = b, column by column of L' (rows of L) */
        const double *Ks = K + (size_t)s * n;
        double y = b[s] / Ks[s];
        b[s] = y;
        for (int t = s + 1; t < n; t++) b[t] -= Ks[t] * y;
    }
    for (int s = n - 1; s >= 0; s--) { /* L x = y */
        const double *Ks = K + (size_t)s * n;
        double v = b[s];
        for (int k = s + 1; k < n; k++) v -= Ks[k] * b[k];
        b[s] = v / Ks[s];
    }
}

/* chol_solve for the m right-hand sides B[j * n .. j * n + n - 1], VL at a time: lane l of X[q] holds entry q
 * of right-hand side j0 + l, and every lane goes through chol_solve's operations in chol_solve's order (one
 * short-vector operation for all lanes), so each column is chol_solve's to the bit. The back substitution's
 * sums, a chain of dependent additions for one right-hand side, run side by side for VL of them. */
static void chol_solve_many(const double *K, int n, double *B, int m, double *X) {
    for (int j0 = 0; j0 < m; j0 += VL) {
        int lanes = m - j0 < VL ? m - j0 : VL;
        for (int q = 0; q < n; q++)
            for (int l = 0; l < VL; l++)
                X[(size_t)q * VL + l] = l < lanes ? B[(size_t)(j0 + l) * n + q] : 0.0;
        for (int s = 0; s < n; s++) {
            const double *Ks = K + (size_t)s * n;
            vd y, bt;
            memcpy(&y, X + (size_t)s * VL, sizeof y);
            y = y / Ks[s];
            memcpy(X + (size_t)s * VL, &y, sizeof y);
            for (int t = s + 1; t < n; t++) {
                memcpy(&bt, X + (size_t)t * VL, sizeof bt);
                bt = bt - Ks[t] * y;
                memcpy(X + (size_t)t * VL, &bt, sizeof bt);
            }
        }
        for (int s = n - 1; s >= 0; s--) {
            const double *Ks = K + (size_t)s * n;
            vd v, bk;
            memcpy(&v, X + (size_t)s * VL, sizeof v);
            for (int k = s + 1; k < n; k++) {
                memcpy(&bk, X + (size_t)k * VL, sizeof bk);
                v = v - Ks[k] * bk;
            }
            v = v / Ks[s];
            memcpy(X + (size_t)s * VL, &v, sizeof v);
        }
        for (int q = 0; q < n; q++)
            for (int l = 0; l < lanes; l++) B[(size_t)(j0 + l) * n + q] = X[(size_t)q * VL + l];
    }
}

/* LU factorisation with partial pivoting of the n x n matrix T in place; 0 on success. */
static int lu_factor(double *T, int n, int *piv) {
    for (int k = 0; k < n; k++) {
        int p = k;
        for (int i = k + 1; i < n; i++)
            if (fabs(T[i * n + k]) > fabs(T[p * n + k])) p = i;
        piv[k] = p;
        if (!(fabs(T[p * n + k]) > 1e-300)) return 1;
        if (p != k)
            for (int j = 0; j < n; j++) {
                double t = T[k * n + j];
                T[k * n + j] = T[p * n + j];
                T[p * n + j] = t;
            }
        for (int i = k + 1; i < n; i++) {
            double f = T[i * n + k] / T[k * n + k];
            T[i * n + k] = f;
            for (int j = k + 1; j < n; j++) T[i * n + j] -= f * T[k * n + j];
        }
    }
    return 0;
}

/* Solve T x = b in place with the factors of lu_factor. */
static void lu_solve(const double *T, int n, const int *piv, double *b) {
    for (int k = 0; k < n; k++) {
        double t = b[k]; b[k] = b[piv[k]]; b[piv[k]] = t;
        for (int i = k + 1; i < n; i++) b[i] -= T[i * n + k] * b[k];
    }
    for (int i = n - 1; i >= 0; i--) {
        double v = b[i];
        for (int j = i + 1; j < n; j++) v -= T[i * n + j] * b[j];
        b[i] = v / T[i * n + i];
    }
}

/* y = W x for W stored as its upper triangle (row stride ld). */
static void symv(const double *W, int ld, int n, const double *x, double *y) {
    for (int s = 0; s < n; s++) y[s] = 0.0;
    for (int s = 0; s < n; s++) {
        const double *Ws = W + (size_t)s * ld;
        double v = Ws[s] * x[s];
        for (int t = s + 1; t < n; t++) {
            v += Ws[t] * x[t];
            y[t] += Ws[t] * x[s];
        }
        y[s] += v;
    }
}

static double dmax(double a, double b) { return a > b ? a : b; }
static double dmin(double a, double b) { return a < b ? a : b; }

/* The Newton system (W + Sigma + delta) dv + J' dnu = b1, J dv - D dnu = b2, solved with the factors of
 * K = W + Sigma + delta + J' G J (in P->L), KJ = K^-1 J' and T = J KJ (I - G D) + D (LU):
 *   q = b1 + J' G b2,  T dnu = J K^-1 q - b2,  dv = K^-1 q - KJ (I - G D) dnu. */
static void kkt_apply(Prob *P, const double *JT, const double *KJ, const double *T, const int *piv,
                      const double *G, const double *D, const double *b1, const double *b2, double *dv,
                      double *dnu) {
    int nv = P->nv, N = P->N;
    for (int q = 0; q < nv; q++) {
        double v = b1[q];
        for (int j = 0; j < N; j++) v += JT[(size_t)j * nv + q] * G[j] * b2[j];
        P->tmp[q] = v;
    }
    chol_solve(P->L, nv, P->tmp);
    for (int j = 0; j < N; j++) {
        double v = -b2[j];
        for (int q = 0; q < nv; q++) v += JT[(size_t)j * nv + q] * P->tmp[q];
        dnu[j] = v;
    }
    lu_solve(T, N, piv, dnu);
    for (int q = 0; q < nv; q++) {
        double v = P->tmp[q];
        for (int j = 0; j < N; j++) v -= KJ[(size_t)j * nv + q] * (1.0 - G[j] * D[j]) * dnu[j];
        dv[q] = v;
    }
}

/* Terminal residual c = Y[Np-N+j] - yeq[j] - sp[j] + sm[j] (hard: without slacks). */
static double terminal(const Prob *P, const double *Y, const double *yeq, const double *sp, const double *sm,
                       double *cval) {
    double nrm = 0.0;
    for (int j = 0; j < P->N; j++) {
        double v = Y[P->Np - P->N + j] - yeq[j];
        if (P->ns) v += -sp[j] + sm[j];
        if (cval) cval[j] = v;
        nrm += fabs(v);
    }
    return nrm;
}

/* Barrier term -mu sum log(slack to every finite bound). */
static double barrier(const Prob *P, const double *U, const double *ulb, const double *uub, const double *sp,
                      const double *sm, double mu) {
    double b = 0.0;
    for (int q = 0; q < P->nv; q++) {
        int k = P->vk[q];
        b -= mu * (log(U[k] - ulb[k]) + log(uub[k] - U[k]));
    }
    for (int j = 0; j < P->ns; j++) b -= mu * (log(sp[j]) + log(sm[j]));
    return b;
}

/* Status codes of nip_solve. */
enum { NIP_OK = 0, NIP_MAX_ITER = 1, NIP_NONFINITE = 2, NIP_LINESEARCH = 3, NIP_FACTOR = 4, NIP_STALLED = 5 };

/*
 * One solve (called through nip_solve). In/out: U (2 Np, stage-major; fixed inputs are set to their bound),
 * sp, sm (N), lamx (2 Np + 2N:
 * CasADi's multipliers of the bounds, z_U - z_L, for U then sp then sm), nu (N, the terminal rows).
 * Out: Y (Np), lamdyn (Np, the dynamics rows Y - eta, CasADi's sign), info[0..6] = objective, iterations,
 * final barrier parameter, max dual infeasibility, max terminal residual, inertia corrections, second-order
 * corrections taken.
 * opts = [tol, max_iter, mu_init, bound_push, warm (0/1), verbose (0/1), stall_iters].
 */
static int solve(void *prob, const double *x0, double r, const double *yeq, double rho, double wc,
                 const double *ulb, const double *uub, int soft, double *U, double *sp, double *sm,
                 double *lamx,
                 double *nu_io, double *Y, double *lamdyn, const double *opts, double *info) {
    Prob *P = (Prob *)prob;
    int N = P->N, Np = P->Np, nu2 = 2 * Np;
    double tol = opts[0], mu = opts[2], push = opts[3];
    int max_iter = (int)opts[1], warm = (int)opts[4], stall_iters = (int)opts[6];
    const double kappa_eps = 10.0, kappa_mu = 0.2, theta_mu = 1.5, kappa_sigma = 1e10, smax = 100.0;
    double *zl = P->zl, *zu = P->zu, *zp = P->zp, *zm = P->zm, *nu = P->nu;
    double *cval = P->w_cval, *D = P->w_D, *G = P->w_G, *e = P->w_e, *b2 = P->w_b2, *r2 = P->w_r2;
    double *cnu = P->w_cnu, *ctrial = P->w_ctrial, *spc = P->w_spc, *smc = P->w_smc, *T = P->w_T;
    int *piv = P->w_piv;

    /* free inputs, the stage-wise column bound, fixed inputs at their bound */
    int nv = 0;
    for (int k = 0; k < nu2; k++) {
        if (uub[k] - ulb[k] > 0.0) {
            P->col[k] = nv;
            P->vk[nv] = k;
            nv++;
        } else {
            P->col[k] = -1;
            U[k] = ulb[k];
        }
        if (k % 2 == 1) P->cmax[k / 2] = nv;
    }
    P->nv = nv;
    P->ld = (nv + 3) & ~3;
    P->ns = soft ? N : 0;

    /* initial point: inside the bounds (IPOPT's bound_push / bound_frac rule), bound multipliers */
    for (int q = 0; q < nv; q++) {
        int k = P->vk[q];
        double lo = ulb[k], hi = uub[k];
        double pl = dmin(push * dmax(1.0, fabs(lo)), push * (hi - lo));
        double pu = dmin(push * dmax(1.0, fabs(hi)), push * (hi - lo));
        U[k] = dmin(dmax(U[k], lo + pl), hi - pu);
        double lx = lamx[k];
        zl[q] = warm ? dmax(-lx, push) : 1.0;
        zu[q] = warm ? dmax(lx, push) : 1.0;
    }
    if (simulate(P, x0, U, Y, 0)) return NIP_NONFINITE;
    /* at_U: h and Y are those of the current U (the last simulate was of U, or of the trial point that
     * became U). It holds at the top of every iteration, whose derivatives therefore need no second pass
     * through the network; only a failed line search leaves it unset. */
    int at_U = 1;
    for (int j = 0; j < P->ns; j++) {
        if (!warm) { /* slacks from the terminal gap of the guess */
            double d = Y[Np - N + j] - yeq[j];
            sp[j] = dmax(d, 0.0);
            sm[j] = dmax(-d, 0.0);
        }
        sp[j] = dmax(sp[j], push);
        sm[j] = dmax(sm[j], push);
        zp[j] = warm ? dmax(-lamx[nu2 + j], push) : 1.0;
        zm[j] = warm ? dmax(-lamx[nu2 + N + j], push) : 1.0;
    }
    for (int j = 0; j < N; j++) nu[j] = warm ? nu_io[j] : 0.0;

    int it = 0, status = NIP_MAX_ITER, ncorr = 0, nsoc = 0;
    double delta_last = 0.0, dual_inf = 0.0, prim_inf = 0.0, err_ref = 0.0;
    int it_ref = 0;
    for (;;) {
        /* derivatives at the current point (at_U holds here: the initial simulate or the accepted trial) */
        for (int i = 0; i < Np; i++) eta_gradient(P, i);
        sensitivities(P);
        gradient(P, r, wc, Y);
        terminal(P, Y, yeq, sp, sm, cval);
        /* optimality error (IPOPT's scaled KKT error, eq. 5 of Waechter & Biegler 2006) */
        double zsum = 0.0, nsum = 0.0;
        dual_inf = 0.0;
        double comp0 = 0.0, compmu = 0.0;
        for (int q = 0; q < nv; q++) {
            int k = P->vk[q];
            double gq = P->grad[q];
            for (int j = 0; j < N; j++) gq += P->S[(size_t)(Np - N + j) * nv + q] * nu[j];
            dual_inf = dmax(dual_inf, fabs(gq - zl[q] + zu[q]));
            double sl = U[k] - ulb[k], su = uub[k] - U[k];
            comp0 = dmax(comp0, dmax(sl * zl[q], su * zu[q]));
            compmu = dmax(compmu, dmax(fabs(sl * zl[q] - mu), fabs(su * zu[q] - mu)));
            zsum += zl[q] + zu[q];
        }
        for (int j = 0; j < P->ns; j++) {
            dual_inf = dmax(dual_inf, fabs(rho - nu[j] - zp[j]));
            dual_inf = dmax(dual_inf, fabs(rho + nu[j] - zm[j]));
            comp0 = dmax(comp0, dmax(sp[j] * zp[j], sm[j] * zm[j]));
            compmu = dmax(compmu, dmax(fabs(sp[j] * zp[j] - mu), fabs(sm[j] * zm[j] - mu)));
            zsum += zp[j] + zm[j];
        }
        prim_inf = 0.0;
        for (int j = 0; j < N; j++) {
            prim_inf = dmax(prim_inf, fabs(cval[j]));
            nsum += fabs(nu[j]);
        }
        int nb = 2 * nv + 2 * P->ns;
        double sd = dmax(smax, (nsum + zsum) / (double)(N + nv + 2 * P->ns)) / smax;
        double sc = dmax(smax, zsum / (double)(nb > 0 ? nb : 1)) / smax;
        double err0 = dmax(dmax(dual_inf / sd, prim_inf), comp0 / sc);
        if (err0 <= tol) { status = NIP_OK; break; }
        if (it >= max_iter) { status = NIP_MAX_ITER; break; }
        /* A warm start sits near the end of the central path (mu at its final value from the first
         * iteration), where Newton steps converge fast. One that has not cut the optimality error tenfold in
         * stall_iters iterations is jammed (steps cut to a few 1e-3 by the fraction to the boundary and the
         * merit function; seen on about 1 warm solve in 50 of bench_mpc's loop, up to 200 iterations
         * without converging); it stops, and the MPC starts again from the same plan with cold
         * multipliers. stall_iters: 20 (CompiledSolver.STALL_ITERS). */
        if (warm) {
            if (it == 0 || err0 < 0.1 * err_ref) {
                err_ref = err0;
                it_ref = it;
            } else if (it - it_ref >= stall_iters) {
                status = NIP_STALLED;
                break;
            }
        }
        /* barrier parameter: monotone Fiacco-McCormick update (IPOPT's default) */
        double errmu = dmax(dmax(dual_inf / sd, prim_inf), compmu / sc);
        while (errmu <= kappa_eps * mu && mu > tol / 10.0) {
            mu = dmax(tol / 10.0, dmin(kappa_mu * mu, pow(mu, theta_mu)));
            compmu = 0.0;
            for (int q = 0; q < nv; q++) {
                int k = P->vk[q];
                double cl = fabs((U[k] - ulb[k]) * zl[q] - mu), cu = fabs((uub[k] - U[k]) * zu[q] - mu);
                compmu = dmax(compmu, dmax(cl, cu));
            }
            for (int j = 0; j < P->ns; j++)
                compmu = dmax(compmu, dmax(fabs(sp[j] * zp[j] - mu), fabs(sm[j] * zm[j] - mu)));
            errmu = dmax(dmax(dual_inf / sd, prim_inf), compmu / sc);
        }
        double tau = dmax(0.99, 1.0 - mu);

        /* Newton step of the barrier problem. The slacks are eliminated, which leaves
         *   (W + Sigma_v) dv + J' dnu = -r_v,   J dv - D dnu = -e,
         * D = 1/Sigma_p + 1/Sigma_m (0 for the hard equality). Near a solution D is tiny (both slacks at 0),
         * and forming J' D^-1 J would swamp W in round-off; so J' G J with G = min(D^-1, GAMMA) is added to
         * the first row (G times the second row, an equivalent system): K = W + Sigma_v + J' G J must be
         * positive definite (IPOPT's inertia condition on the null space of J, where G < D^-1 makes the
         * test slightly stricter), then dnu from an N x N system and dv by back substitution:
         *   (J K^-1 J' (I - G D) + D) dnu = e + J K^-1 q,   dv = K^-1 (q - J' (I - G D) dnu),
         *   q = -r_v - J' G e.                                                                         */
        adjoints(P, r, wc, Y, nu);
        hessian(P, wc);
        const double GAMMA = 1e6;
        for (int j = 0; j < N; j++) {
            if (P->ns) {
                double Sp = zp[j] / sp[j], Sm = zm[j] / sm[j];
                double rp = rho - nu[j] - mu / sp[j], rm = rho + nu[j] - mu / sm[j];
                D[j] = 1.0 / Sp + 1.0 / Sm;
                e[j] = cval[j] + rp / Sp - rm / Sm;
                G[j] = D[j] * GAMMA > 1.0 ? 1.0 / D[j] : GAMMA;
            } else {
                D[j] = 0.0;
                e[j] = cval[j];
                G[j] = GAMMA;
            }
        }
        const double *JT = P->S + (size_t)(Np - N) * nv; /* J = rows Np-N.. of S (N x nv) */
        for (int q = 0; q < nv; q++) {
            int k = P->vk[q];
            double gq = P->grad[q];
            for (int j = 0; j < N; j++) gq += JT[(size_t)j * nv + q] * nu[j];
            double sl = U[k] - ulb[k], su = uub[k] - U[k];
            P->rhs[q] = -(gq - mu / sl + mu / su); /* -r_v */
        }
        for (int j = 0; j < N; j++) b2[j] = -e[j];
        double delta = 0.0;
        int factored = 0;
        for (int attempt = 0; attempt < 40; attempt++) {
            double *cj = P->w_cj;
            for (int s = 0; s < nv; s++) {
                int ks = P->vk[s];
                const double *Ws = P->W + (size_t)s * P->ld;
                double *Ls = P->L + (size_t)s * nv;
                for (int j = 0; j < N; j++) cj[j] = JT[(size_t)j * nv + s] * G[j];
                /* Ls[t] = Ws[t] + sum_j (J'_sj G_j) J'_tj, the sum over j in order: VL columns t at once */
                int t = s;
                for (; t + VL <= nv; t += VL) {
                    vd v, jt;
                    memcpy(&v, Ws + t, sizeof v);
                    for (int j = 0; j < N; j++) {
                        memcpy(&jt, JT + (size_t)j * nv + t, sizeof jt);
                        v = v + cj[j] * jt;
                    }
                    memcpy(Ls + t, &v, sizeof v);
                }
                for (; t < nv; t++) {
                    double v = Ws[t];
                    for (int j = 0; j < N; j++) v += cj[j] * JT[(size_t)j * nv + t];
                    Ls[t] = v;
                }
                P->dk[s] = zl[s] / (U[ks] - ulb[ks]) + zu[s] / (uub[ks] - U[ks]) + delta;
                Ls[s] += P->dk[s];
            }
            if (!cholesky(P->L, nv)) { factored = 1; break; }
            /* inertia correction (IPOPT's rule: 1e-4 or a third of the last, then grow by 8, first by 100) */
            ncorr++;
            if (delta == 0.0) delta = delta_last == 0.0 ? 1e-4 : dmax(1e-20, delta_last / 3.0);
            else delta *= (delta_last == 0.0 ? 100.0 : 8.0);
        }
        if (!factored) { status = NIP_FACTOR; break; }
        delta_last = delta;
        /* KJ = K^-1 J' (nv x N, column j in P->M + j nv); T = J KJ (I - G D) + D, LU-factored */
        double *KJ = P->M;
        memcpy(KJ, JT, sizeof(double) * (size_t)N * nv);
        chol_solve_many(P->L, nv, KJ, N, P->w_X);
        for (int i2 = 0; i2 < N; i2++)
            for (int j = 0; j < N; j++) {
                double t = 0.0;
                const double *colj = KJ + (size_t)j * nv;
                for (int q = 0; q < nv; q++) t += JT[(size_t)i2 * nv + q] * colj[q];
                T[i2 * N + j] = t * (1.0 - G[j] * D[j]) + (i2 == j ? D[j] : 0.0);
            }
        if (lu_factor(T, N, piv)) { status = NIP_FACTOR; break; }
        kkt_apply(P, JT, KJ, T, piv, G, D, P->rhs, b2, P->dv, P->dnu);
        /* two steps of iterative refinement on the system itself, (W + Sigma + delta) dv + J' dnu = b1,
         * J dv - D dnu = b2: the factorisation with G J' J added is exact algebra but loses digits when G
         * is large (a terminal equality that holds), and the refinement wins them back */
        for (int ref = 0; ref < 2; ref++) {
            symv(P->W, P->ld, nv, P->dv, P->r1);
            for (int q = 0; q < nv; q++) {
                double v = P->rhs[q] - P->r1[q] - P->dk[q] * P->dv[q];
                for (int j = 0; j < N; j++) v -= JT[(size_t)j * nv + q] * P->dnu[j];
                P->r1[q] = v;
            }
            for (int j = 0; j < N; j++) {
                double v = b2[j] + D[j] * P->dnu[j];
                for (int q = 0; q < nv; q++) v -= JT[(size_t)j * nv + q] * P->dv[q];
                r2[j] = v;
            }
            kkt_apply(P, JT, KJ, T, piv, G, D, P->r1, r2, P->cv, cnu);
            for (int q = 0; q < nv; q++) P->dv[q] += P->cv[q];
            for (int j = 0; j < N; j++) P->dnu[j] += cnu[j];
        }
        for (int j = 0; j < P->ns; j++) {
            double Sp = zp[j] / sp[j], Sm = zm[j] / sm[j];
            double rp = rho - nu[j] - mu / sp[j], rm = rho + nu[j] - mu / sm[j];
            P->dsp[j] = (-rp + P->dnu[j]) / Sp;
            P->dsm[j] = (-rm - P->dnu[j]) / Sm;
            P->dzp[j] = mu / sp[j] - zp[j] - Sp * P->dsp[j];
            P->dzm[j] = mu / sm[j] - zm[j] - Sm * P->dsm[j];
        }
        for (int q = 0; q < nv; q++) {
            int k = P->vk[q];
            double sl = U[k] - ulb[k], su = uub[k] - U[k];
            P->dzl[q] = mu / sl - zl[q] - zl[q] / sl * P->dv[q];
            P->dzu[q] = mu / su - zu[q] + zu[q] / su * P->dv[q];
        }
        /* fraction to the boundary */
        double ap = 1.0, ad = 1.0;
        for (int q = 0; q < nv; q++) {
            int k = P->vk[q];
            double sl = U[k] - ulb[k], su = uub[k] - U[k], d = P->dv[q];
            if (d < 0.0) ap = dmin(ap, -tau * sl / d);
            if (d > 0.0) ap = dmin(ap, tau * su / d);
            if (P->dzl[q] < 0.0) ad = dmin(ad, -tau * zl[q] / P->dzl[q]);
            if (P->dzu[q] < 0.0) ad = dmin(ad, -tau * zu[q] / P->dzu[q]);
        }
        for (int j = 0; j < P->ns; j++) {
            if (P->dsp[j] < 0.0) ap = dmin(ap, -tau * sp[j] / P->dsp[j]);
            if (P->dsm[j] < 0.0) ap = dmin(ap, -tau * sm[j] / P->dsm[j]);
            if (P->dzp[j] < 0.0) ad = dmin(ad, -tau * zp[j] / P->dzp[j]);
            if (P->dzm[j] < 0.0) ad = dmin(ad, -tau * zm[j] / P->dzm[j]);
        }
        /* backtracking on the l1 merit function phi_mu + pi ||c||_1 (Armijo, eta = 1e-8) */
        double pi = 0.0;
        for (int j = 0; j < N; j++) pi = dmax(pi, fabs(nu[j] + P->dnu[j]));
        pi = 2.0 * pi + 1.0;
        double f0 = objective(P, x0, r, rho, wc, U, Y, sp, sm);
        double phi0 = f0 + barrier(P, U, ulb, uub, sp, sm, mu) + pi * terminal(P, Y, yeq, sp, sm, NULL);
        double dphi = 0.0;
        for (int q = 0; q < nv; q++) {
            int k = P->vk[q];
            dphi += (P->grad[q] - mu / (U[k] - ulb[k]) + mu / (uub[k] - U[k])) * P->dv[q];
        }
        for (int j = 0; j < P->ns; j++)
            dphi += (rho - mu / sp[j]) * P->dsp[j] + (rho - mu / sm[j]) * P->dsm[j];
        double cn = 0.0;
        for (int j = 0; j < N; j++) cn += fabs(cval[j]);
        dphi -= pi * cn;
        double alpha = ap;
        int accepted = 0, soc = 0;
        for (int ls = 0; ls < 40; ls++) {
            for (int k = 0; k < nu2; k++) P->Ut[k] = U[k];
            for (int q = 0; q < nv; q++) P->Ut[P->vk[q]] = U[P->vk[q]] + alpha * P->dv[q];
            for (int j = 0; j < P->ns; j++) {
                P->spt[j] = sp[j] + alpha * P->dsp[j];
                P->smt[j] = sm[j] + alpha * P->dsm[j];
            }
            double phi = NAN;
            at_U = 0;
            if (!simulate(P, x0, P->Ut, P->Yt, 0))
                phi = objective(P, x0, r, rho, wc, P->Ut, P->Yt, P->spt, P->smt)
                      + barrier(P, P->Ut, ulb, uub, P->spt, P->smt, mu)
                      + pi * terminal(P, P->Yt, yeq, P->spt, P->smt, ctrial);
            /* accept on sufficient decrease, or when the change is at round-off level */
            if (isfinite(phi) && (phi <= phi0 + 1e-8 * alpha * dphi
                                  || fabs(phi - phi0) <= 1e-13 * (1.0 + fabs(phi0)))) {
                accepted = 1;
                break;
            }
            if (ls == 0 && isfinite(phi)) {
                /* second-order correction of the full step (the curvature of the terminal rows can make
                 * the merit function reject a good Newton step near a solution, the Maratos effect):
                 * J d = -c(x + d) in the metric of the Newton matrix, added to the step, tried once */
                for (int j = 0; j < N; j++) r2[j] = -ctrial[j];
                for (int q = 0; q < nv; q++) P->r1[q] = 0.0;
                kkt_apply(P, JT, P->M, T, piv, G, D, P->r1, r2, P->cv, cnu);
                int inside = 1;
                for (int q = 0; q < nv && inside; q++) {
                    int k = P->vk[q];
                    double u = P->Ut[k] + P->cv[q];
                    inside = (u - ulb[k]) >= (1.0 - tau) * (U[k] - ulb[k])
                             && (uub[k] - u) >= (1.0 - tau) * (uub[k] - U[k]);
                }
                for (int j = 0; j < P->ns && inside; j++) {
                    spc[j] = P->spt[j] + cnu[j] * sp[j] / zp[j];
                    smc[j] = P->smt[j] - cnu[j] * sm[j] / zm[j];
                    inside = spc[j] >= (1.0 - tau) * sp[j] && smc[j] >= (1.0 - tau) * sm[j];
                }
                if (inside) {
                    for (int q = 0; q < nv; q++) P->Ut[P->vk[q]] += P->cv[q];
                    for (int j = 0; j < P->ns; j++) { P->spt[j] = spc[j]; P->smt[j] = smc[j]; }
                    at_U = 0;
                    if (!simulate(P, x0, P->Ut, P->Yt, 0)) {
                        double phic = objective(P, x0, r, rho, wc, P->Ut, P->Yt, P->spt, P->smt)
                                      + barrier(P, P->Ut, ulb, uub, P->spt, P->smt, mu)
                                      + pi * terminal(P, P->Yt, yeq, P->spt, P->smt, NULL);
                        if (isfinite(phic) && phic <= phi0 + 1e-8 * alpha * dphi) {
                            accepted = soc = 1;
                            break;
                        }
                    }
                }
            }
            alpha *= 0.5;
        }
        nsoc += soc;
        if (opts[5] > 0)
            fprintf(stderr, "it %3d mu %.1e dual %.2e prim %.2e comp %.2e delta %.1e ap %.2e ad %.2e "
                    "alpha %.2e phi0 %.10e soc %d\n",
                    it, mu, dual_inf, prim_inf, comp0, delta, ap, ad, alpha, phi0, soc);
        if (!accepted) { status = NIP_LINESEARCH; break; }
        memcpy(Y, P->Yt, sizeof(double) * Np); /* the accepted trial was the last one simulated */
        at_U = 1;
        for (int q = 0; q < nv; q++) {
            int k = P->vk[q];
            U[k] = P->Ut[k];
            zl[q] += ad * P->dzl[q];
            zu[q] += ad * P->dzu[q];
            /* keep the bound multipliers near the central path (IPOPT's kappa_sigma safeguard) */
            double sl = U[k] - ulb[k], su = uub[k] - U[k];
            zl[q] = dmax(dmin(zl[q], kappa_sigma * mu / sl), mu / (kappa_sigma * sl));
            zu[q] = dmax(dmin(zu[q], kappa_sigma * mu / su), mu / (kappa_sigma * su));
        }
        for (int j = 0; j < P->ns; j++) {
            sp[j] = P->spt[j];
            sm[j] = P->smt[j];
            zp[j] += ad * P->dzp[j];
            zm[j] += ad * P->dzm[j];
            zp[j] = dmax(dmin(zp[j], kappa_sigma * mu / sp[j]), mu / (kappa_sigma * sp[j]));
            zm[j] = dmax(dmin(zm[j], kappa_sigma * mu / sm[j]), mu / (kappa_sigma * sm[j]));
        }
        for (int j = 0; j < N; j++) nu[j] += alpha * P->dnu[j];
        it++;
    }

    /* outputs in CasADi's conventions: lam_x = z_U - z_L, lam_g of the dynamics rows Y - eta = -mu */
    if (status != NIP_NONFINITE) {
        if (!at_U) simulate(P, x0, U, Y, 1); /* else h, Y and gz are those of U already */
        adjoints(P, r, wc, Y, nu);
        for (int i = 0; i < Np; i++) lamdyn[i] = -P->mu[i];
    }
    for (int k = 0; k < nu2 + 2 * N; k++) lamx[k] = 0.0;
    for (int q = 0; q < nv; q++) lamx[P->vk[q]] = zu[q] - zl[q];
    if (status != NIP_NONFINITE) {
        /* a fixed input's multiplier is minus the gradient of the Lagrangian in it (what IPOPT reports):
         * dL/du[a,k] = wc lam + mu_k d eta_k/d u_k + sum_{l=k+1}^{k+N} mu_l d eta_l/d u_k (the input is the
         * current one of z_k and window entry k - l + N of z_l). After the shift of the plan this becomes
         * the warm start of the bound multipliers of a free input, so it must not be left at 0. */
        for (int k = 0; k < Np; k++)
            for (int a = 0; a < 2; a++) {
                if (P->col[2 * k + a] >= 0) continue;
                double g = wc * P->lam + P->mu[k] * P->gz[(size_t)k * P->nz + 3 * N + a];
                for (int l = k + 1; l <= k + N && l < Np; l++)
                    g += P->mu[l] * P->gz[(size_t)l * P->nz + 3 * (k - l + N) + 1 + a];
                lamx[2 * k + a] = -g;
            }
    }
    for (int j = 0; j < P->ns; j++) {
        lamx[nu2 + j] = -zp[j];
        lamx[nu2 + N + j] = -zm[j];
    }
    if (!P->ns)
        for (int j = 0; j < N; j++) sp[j] = sm[j] = 0.0;
    for (int j = 0; j < N; j++) nu_io[j] = nu[j];
    info[0] = objective(P, x0, r, rho, wc, U, Y, sp, sm);
    info[1] = it;
    info[2] = mu;
    info[3] = dual_inf;
    info[4] = prim_inf;
    info[5] = ncorr;
    info[6] = nsoc;
    return status;
}

/* What a Newton step uses, at the inputs U (2 Np) for the terminal multipliers nu (N): the outputs Y (Np),
 * the gradient of the objective (nv) and the condensed Hessian of the Lagrangian W (nv x nv, both triangles)
 * in the free inputs (ulb < uub). Returns nv, or -1 on a non-finite output. For the tests. */
int nip_derivatives(void *prob, const double *x0, double r, double wc, const double *ulb, const double *uub,
                    const double *U, const double *nu, int soft, double *Y, double *W, double *grad) {
    Prob *P = (Prob *)prob;
    int nv = 0, nu2 = 2 * P->Np;
    for (int k = 0; k < nu2; k++) {
        if (uub[k] - ulb[k] > 0.0) { P->col[k] = nv; P->vk[nv] = k; nv++; }
        else P->col[k] = -1;
        if (k % 2 == 1) P->cmax[k / 2] = nv;
    }
    P->nv = nv;
    P->ld = (nv + 3) & ~3;
    P->ns = soft ? P->N : 0;
    if (simulate(P, x0, U, Y, 1)) return -1;
    sensitivities(P);
    gradient(P, r, wc, Y);
    adjoints(P, r, wc, Y, nu);
    hessian(P, wc);
    for (int s = 0; s < nv; s++)
        for (int t = 0; t < nv; t++) W[s * nv + t] = s <= t ? P->W[s * P->ld + t] : P->W[t * P->ld + s];
    for (int q = 0; q < nv; q++) grad[q] = P->grad[q];
    return nv;
}

/*
 * The entry point: one solve with all arguments in one buffer (one pointer to pass from Python), laid out as
 *   x0 (3N) | r, rho, wc, soft | yeq (N) | ulb, uub, U (2 Np each) | sp, sm (N each) | lamx (2 Np + 2N) |
 *   nu (N) | Y, lamdyn (Np each) | opts (7) | info (7)
 * (tcu_lib.control.compiled.Layout builds the same offsets). Returns the status of solve().
 */
#define NIP_OPTS 7
#define NIP_INFO 7

/* Length of that buffer for window N and horizon Np (compiled.py checks its Layout against it). */
int nip_buffer_size(int N, int Np) { return 3 * N + 4 + N + 6 * Np + 2 * N + 2 * Np + 2 * N + N + 2 * Np
                                            + NIP_OPTS + NIP_INFO; }

int nip_solve(void *prob, double *b) {
    Prob *P = (Prob *)prob;
    int N = P->N, Np = P->Np;
    double *x0 = b, *sc = x0 + 3 * N, *yeq = sc + 4, *ulb = yeq + N, *uub = ulb + 2 * Np, *U = uub + 2 * Np;
    double *sp = U + 2 * Np, *sm = sp + N, *lamx = sm + N, *nu = lamx + 2 * Np + 2 * N, *Y = nu + N;
    double *lamdyn = Y + Np, *opts = lamdyn + Np, *info = opts + NIP_OPTS;
    return solve(prob, x0, sc[0], yeq, sc[1], sc[2], ulb, uub, sc[3] != 0.0, U, sp, sm, lamx, nu, Y, lamdyn,
                 opts, info);
}

/* Outputs Y (Np) of the model from x0 (3N) under the inputs U (2 Np, stage-major): 0, or 1 if not finite. */
int nip_simulate(void *prob, const double *x0, const double *U, double *Y) {
    return simulate((Prob *)prob, x0, U, Y, 0);
}
