/* A primal-dual interior-point solver for the linear MPC's QP (eq. 16 with the model of eq. 4), in C.
 *
 * Compiled on first use by tcu_lib.control.linear_qp (gcc, cached on disk beside the NNARX solver) and called
 * through ctypes; the method is documented in the docstring of that module, the comments here name the
 * equations.
 *
 * Problem (the condensed formulation of tcu_lib.control.ocp: the inputs and the terminal slacks are the
 * variables, the states follow from the inputs):
 *
 *   min  wc * sum_{i=0}^{Np-1} [(y_i - r)^2 + lam (u_heat_i + u_cool_i)] + rho * sum (sp + sm)
 *   s.t. x_{i+1} = A x_i + B u_i + c,  x_0 = x,  y_i = C x_i              (eq. 4, eliminated by simulation)
 *        x_Np - xeq - sp + sm = 0                                         (eq. 16e, softened: 2 rows)
 *        ulb <= u_i <= uub,  sp, sm >= 0 (or fixed to 0: the hard terminal equality)
 *
 * Newton step: with the states eliminated, the reduced Hessian in the inputs is H + Sigma (H = 2 wc M'M of
 * the tracking term, Sigma the diagonal of the bound barriers). Solving with it is an unconstrained
 * linear-quadratic problem along the horizon, so a Riccati recursion does it in O(Np) operations on 2 x 2
 * blocks, instead of a dense factorisation in the 60 inputs; the two terminal rows are added by their 2 x 2
 * Schur complement (the responses of the inputs to a unit multiplier on each row). Mehrotra's
 * predictor-corrector on the complementarity pairs; one step length for primal and dual variables.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    int Np;
    double A[4], B[4], c[2], C[2];  /* row-major 2 x 2 matrices; C the output row */
    double lam;                     /* energy weight lambda of eq. (14) */
    /* workspace, Np stages of 2 inputs or Np + 1 states of 2 entries */
    double *x, *u, *zl, *zu, *gl, *gu, *igl, *igu, *Sig, *rd, *v;
    double *du, *dzl, *dzu, *dua, *dzla, *dzua, *du0, *dphi0, *dphi1, *phi0, *phi1;
    double *P, *Re, *K, *Se;        /* Riccati: value Hessians (Np+1 x 4), Re^-1 (Np x 3), gains K, B'PA */
    int *fixed;                     /* 2 Np: input fixed (lb = ub) */
} QP;

void lqp_free(void *p) {
    QP *q = (QP *)p;
    if (!q) return;
    free(q->x); /* the one block of every array */
    free(q->fixed);
    free(q);
}

void *lqp_create(int Np, const double *A, const double *B, const double *c, const double *C, double lam) {
    if (Np < 1) return NULL;
    QP *q = (QP *)calloc(1, sizeof(QP));
    if (!q) return NULL;
    q->Np = Np;
    memcpy(q->A, A, sizeof q->A);
    memcpy(q->B, B, sizeof q->B);
    memcpy(q->c, c, sizeof q->c);
    memcpy(q->C, C, sizeof q->C);
    q->lam = lam;
    /* the arrays, in one block: per stage 2 doubles (one per input) unless listed otherwise */
    size_t n2 = 2 * (size_t)Np;
    double **ptr[] = {&q->x, &q->u, &q->zl, &q->zu, &q->gl, &q->gu, &q->igl, &q->igu, &q->Sig, &q->rd,
                      &q->v, &q->du, &q->dzl, &q->dzu, &q->dua, &q->dzla, &q->dzua, &q->du0, &q->dphi0,
                      &q->dphi1, &q->phi0, &q->phi1, &q->P, &q->Re, &q->K, &q->Se};
    size_t len[] = {n2 + 2, n2, n2, n2, n2, n2, n2, n2, n2, n2, n2, n2, n2, n2, n2, n2, n2, n2, n2, n2, n2,
                    n2, 2 * n2 + 4, 3 * (size_t)Np, 2 * n2, 2 * n2};
    size_t narr = sizeof len / sizeof len[0], total = 0;
    for (size_t k = 0; k < narr; k++) total += len[k];
    double *block = (double *)calloc(total, sizeof(double));
    q->fixed = (int *)calloc(2 * (size_t)Np, sizeof(int));
    if (!block || !q->fixed) {
        free(block);
        free(q->fixed);
        free(q);
        return NULL;
    }
    for (size_t k = 0, off = 0; k < narr; off += len[k], k++) *ptr[k] = block + off;
    return q;
}

/* x_0 = x, x_{i+1} = A x_i + B u_i + c (eq. 4); the states x_0..x_Np */
static void simulate(const QP *q, const double *x0, const double *u, double *x) {
    const double *A = q->A, *B = q->B;
    x[0] = x0[0];
    x[1] = x0[1];
    for (int i = 0; i < q->Np; i++) {
        const double *xi = x + 2 * i, *ui = u + 2 * i;
        x[2 * i + 2] = A[0] * xi[0] + A[1] * xi[1] + B[0] * ui[0] + B[1] * ui[1] + q->c[0];
        x[2 * i + 3] = A[2] * xi[0] + A[3] * xi[1] + B[2] * ui[0] + B[3] * ui[1] + q->c[1];
    }
}

/* Gradient of the Lagrangian wc * stage + nu' (x_Np - ...) in the inputs, by the adjoint recursion:
 * adj_Np = nu, adj_i = A' adj_{i+1} + 2 wc C' (y_i - r) (i >= 1), g_i = wc lam 1 + B' adj_{i+1} */
static void gradient(QP *q, double r, double wc, const double *nu, double *g) {
    const double *A = q->A, *B = q->B, *C = q->C, *x = q->x;
    double a0 = nu[0], a1 = nu[1];
    for (int i = q->Np - 1; i >= 0; i--) {
        g[2 * i] = wc * q->lam + B[0] * a0 + B[2] * a1;
        g[2 * i + 1] = wc * q->lam + B[1] * a0 + B[3] * a1;
        double e = 2.0 * wc * (C[0] * x[2 * i] + C[1] * x[2 * i + 1] - r);
        double b0 = A[0] * a0 + A[2] * a1 + C[0] * e, b1 = A[1] * a0 + A[3] * a1 + C[1] * e;
        a0 = b0;
        a1 = b1;
    }
}

/* Riccati factorisation of the LQ problem min sum 0.5 du' Sig du + 0.5 dx' Q dx (Q = 2 wc C'C on x_1 ..
 * x_Np-1) along dx_{i+1} = A dx_i + B du_i, dx_0 = 0. Fixed inputs get a zero column of B and Re_jj = 1.
 * Returns 0, or 1 if some Re is not positive definite. */
static int factor(QP *q, double wc) {
    const double *A = q->A;
    int Np = q->Np;
    double *P = q->P + 4 * Np;
    P[0] = P[1] = P[2] = P[3] = 0.0; /* x_Np enters through the terminal rows only */
    for (int i = Np - 1; i >= 0; i--) {
        const double *Pn = q->P + 4 * (i + 1);
        double B[4];
        memcpy(B, q->B, sizeof B);
        for (int j = 0; j < 2; j++)
            if (q->fixed[2 * i + j]) B[j] = B[2 + j] = 0.0;
        /* PB = P_{i+1} B, PA = P_{i+1} A */
        double PB[4], PA[4];
        for (int a = 0; a < 2; a++)
            for (int b = 0; b < 2; b++) {
                PB[2 * a + b] = Pn[2 * a] * B[b] + Pn[2 * a + 1] * B[2 + b];
                PA[2 * a + b] = Pn[2 * a] * A[b] + Pn[2 * a + 1] * A[2 + b];
            }
        /* Re = Sig_i + B' P B, Se = B' P A */
        double Re[4], *Se = q->Se + 4 * i;
        for (int a = 0; a < 2; a++)
            for (int b = 0; b < 2; b++) {
                Re[2 * a + b] = B[a] * PB[b] + B[2 + a] * PB[2 + b];
                Se[2 * a + b] = B[a] * PA[b] + B[2 + a] * PA[2 + b];
            }
        for (int j = 0; j < 2; j++) {
            if (q->fixed[2 * i + j]) {
                Re[2 * j + j] = 1.0;
                Re[2 * j + 1 - j] = Re[2 * (1 - j) + j] = 0.0;
            } else {
                Re[2 * j + j] += q->Sig[2 * i + j];
            }
        }
        /* Re^-1 (2 x 2, by its adjugate); Re must be positive definite */
        double det = Re[0] * Re[3] - Re[1] * Re[2];
        if (!(Re[0] > 0.0) || !(det > 0.0)) return 1;
        double id = 1.0 / det, *Ri = q->Re + 3 * i; /* Re^-1 as (00, 01, 11) */
        Ri[0] = Re[3] * id;
        Ri[1] = -Re[1] * id;
        Ri[2] = Re[0] * id;
        /* K = -Re^-1 Se */
        double *K = q->K + 4 * i;
        for (int b = 0; b < 2; b++) {
            K[b] = -(Ri[0] * Se[b] + Ri[1] * Se[2 + b]);
            K[2 + b] = -(Ri[1] * Se[b] + Ri[2] * Se[2 + b]);
        }
        /* P_i = Q + A' P A + Se' K */
        double *Pi = q->P + 4 * i;
        for (int a = 0; a < 2; a++)
            for (int b = 0; b < 2; b++)
                Pi[2 * a + b] = A[a] * PA[b] + A[2 + a] * PA[2 + b] + Se[a] * K[b] + Se[2 + a] * K[2 + b]
                                + (i > 0 ? 2.0 * wc * q->C[a] * q->C[b] : 0.0);
    }
    return 0;
}

/* du = -(H + Sig)^-1 v for an input-space vector v (fixed inputs: du = 0), and dxN = Phi du (the terminal
 * state's response): the linear sweeps of the factorised LQ problem, for m = 1 or 2 vectors at once (v, du,
 * dxN of the second at v2, du2, dxN + 2; the two recursions side by side) */
static void sweep(QP *q, int m, const double *v, double *du, const double *v2, double *du2, double *dxN) {
    const double *A = q->A, *B = q->B;
    int Np = q->Np;
    const double *vs[2] = {v, v2};
    double *dus[2] = {du, du2};
    double p[2][2] = {{0.0, 0.0}, {0.0, 0.0}}; /* linear terms of the value function */
    for (int i = Np - 1; i >= 0; i--) {
        const double *Ri = q->Re + 3 * i, *Se = q->Se + 4 * i;
        int f0 = q->fixed[2 * i], f1 = q->fixed[2 * i + 1];
        for (int s = 0; s < m; s++) {
            double *ps = p[s];
            /* k = -Re^-1 (v_i + B' p_{i+1}) */
            double t0 = f0 ? 0.0 : vs[s][2 * i] + B[0] * ps[0] + B[2] * ps[1];
            double t1 = f1 ? 0.0 : vs[s][2 * i + 1] + B[1] * ps[0] + B[3] * ps[1];
            double k0 = -(Ri[0] * t0 + Ri[1] * t1), k1 = -(Ri[1] * t0 + Ri[2] * t1);
            dus[s][2 * i] = k0; /* k_i, until the forward pass */
            dus[s][2 * i + 1] = k1;
            /* p_i = A' p_{i+1} + Se' k */
            double n0 = A[0] * ps[0] + A[2] * ps[1] + Se[0] * k0 + Se[2] * k1;
            double n1 = A[1] * ps[0] + A[3] * ps[1] + Se[1] * k0 + Se[3] * k1;
            ps[0] = n0;
            ps[1] = n1;
        }
    }
    for (int s = 0; s < m; s++) {
        double x0 = 0.0, x1 = 0.0, *d = dus[s];
        for (int i = 0; i < Np; i++) {
            const double *K = q->K + 4 * i;
            double d0 = K[0] * x0 + K[1] * x1 + d[2 * i], d1 = K[2] * x0 + K[3] * x1 + d[2 * i + 1];
            d[2 * i] = d0;
            d[2 * i + 1] = d1;
            double n0 = A[0] * x0 + A[1] * x1 + B[0] * d0 + B[1] * d1;
            double n1 = A[2] * x0 + A[3] * x1 + B[2] * d0 + B[3] * d1;
            x0 = n0;
            x1 = n1;
        }
        dxN[2 * s] = x0;
        dxN[2 * s + 1] = x1;
    }
}

/* dxN = Phi du: the terminal state's response to the input step du (dx_0 = 0) */
static void response(const QP *q, const double *du, double *dxN) {
    const double *A = q->A, *B = q->B;
    double x0 = 0.0, x1 = 0.0;
    for (int i = 0; i < q->Np; i++) {
        const double *d = du + 2 * i;
        double n0 = A[0] * x0 + A[1] * x1 + B[0] * d[0] + B[1] * d[1];
        double n1 = A[2] * x0 + A[3] * x1 + B[2] * d[0] + B[3] * d[1];
        x0 = n0;
        x1 = n1;
    }
    dxN[0] = x0;
    dxN[1] = x1;
}

static double dmax(double a, double b) { return a > b ? a : b; }
static double dmin(double a, double b) { return a < b ? a : b; }

/* The largest step in (0, 1] that keeps v + a dv >= 0 for the n pairs */
static double max_step(const double *v, const double *dv, int n, double amax) {
    for (int k = 0; k < n; k++)
        if (dv[k] < 0.0 && v[k] + amax * dv[k] < 0.0) amax = -v[k] / dv[k];
    return amax;
}

/* Buffer layout (tcu_lib.control.linear_qp.Layout, which compares itself with lqp_offsets): p = (x0 (2), r,
 * xeq (2), rho, wc) as the MPC's parameters, soft (1), ulb, uub, U (2 Np each; U in: the guess, out: the
 * solution), sp, sm (2 each, out), lamx (2 Np + 4, out), nu (2, out), y (Np + 1, out), xN (2, out), opts
 * (tol, max_iter, verbose), info (objective, iterations, mu, dual_inf, primal_inf, stage, penalty; out) */
enum { F_P, F_SOFT, F_ULB, F_UUB, F_U, F_SP, F_SM, F_LAMX, F_NU, F_Y, F_XN, F_OPTS, F_INFO, F_END };

/* o[f]: offset of field f; o[F_END]: the buffer's length */
static void layout(int Np, int *o) {
    int n = 2 * Np, size[F_END] = {7, 1, n, n, n, 2, 2, n + 4, 2, Np + 1, 2, 3, 7};
    o[0] = 0;
    for (int f = 0; f < F_END; f++) o[f + 1] = o[f] + size[f];
}

int lqp_buffer_size(int Np) {
    int o[F_END + 1];
    layout(Np, o);
    return o[F_END];
}

/* The offsets of the fields into out (F_END + 1 ints, the last the length); returns their number */
int lqp_offsets(int Np, int *out) {
    layout(Np, out);
    return F_END + 1;
}

/* Status: 0 solved, 1 iteration limit, 2 a non-finite number, 4 a factorisation failed */
int lqp_solve(void *prob, double *b) {
    QP *q = (QP *)prob;
    int Np = q->Np, n = 2 * Np, o[F_END + 1];
    layout(Np, o);
    const double *x0 = b + o[F_P], *xeq = b + o[F_P] + 3;
    double r = b[o[F_P] + 2], rho = b[o[F_P] + 5], wc = b[o[F_P] + 6];
    int soft = b[o[F_SOFT]] != 0.0;
    const double *ulb = b + o[F_ULB], *uub = b + o[F_UUB];
    double *U = b + o[F_U], *sp = b + o[F_SP], *sm = b + o[F_SM], *lamx = b + o[F_LAMX], *nuo = b + o[F_NU];
    double *yo = b + o[F_Y], *xNo = b + o[F_XN], *opts = b + o[F_OPTS], *info = b + o[F_INFO];
    double tol = opts[0];
    int max_iter = (int)opts[1];
    double *u = q->u, *x = q->x, *zl = q->zl, *zu = q->zu, *gl = q->gl, *gu = q->gu, *rd = q->rd;
    double zp[2] = {0.0, 0.0}, zm[2] = {0.0, 0.0}, nu[2] = {0.0, 0.0};
    double spv[2] = {0.0, 0.0}, smv[2] = {0.0, 0.0};
    int nfree = 0;

    /* start: the guess pushed into the box by a tenth of its width */
    for (int k = 0; k < n; k++) {
        double w = uub[k] - ulb[k];
        q->fixed[k] = !(w > 0.0);
        u[k] = q->fixed[k] ? ulb[k] : dmin(dmax(U[k], ulb[k] + 0.1 * w), uub[k] - 0.1 * w);
        nfree += !q->fixed[k];
    }
    simulate(q, x0, u, x);
    /* scale of the dual residuals: the largest entry of the objective's gradient at the start */
    double scale = dmax(1.0, dmax(wc * q->lam, soft ? rho : 0.0));
    for (int i = 1; i < Np; i++)
        scale = dmax(scale, 2.0 * wc * fabs(q->C[0] * x[2 * i] + q->C[1] * x[2 * i + 1] - r));
    /* bound multipliers: a hundredth of that scale (at least 1): measured on the 400 ticks of
     * benchmarks/bench_mpc.py's closed loop, 9-10 iterations in the median against 14 with 1 */
    double z0 = dmax(1.0, 0.01 * scale);
    for (int k = 0; k < n; k++) {
        gl[k] = q->fixed[k] ? 0.0 : u[k] - ulb[k];
        gu[k] = q->fixed[k] ? 0.0 : uub[k] - u[k];
        zl[k] = zu[k] = q->fixed[k] ? 0.0 : z0;
    }
    /* Phi' e_j: the inputs' gradient of the terminal state's entry j (B' (A')^(Np-1-i) e_j) */
    for (int j = 0; j < 2; j++) {
        double *phi = j ? q->phi1 : q->phi0, a0 = j == 0, a1 = j == 1;
        for (int i = Np - 1; i >= 0; i--) {
            phi[2 * i] = q->B[0] * a0 + q->B[2] * a1;
            phi[2 * i + 1] = q->B[1] * a0 + q->B[3] * a1;
            double b0 = q->A[0] * a0 + q->A[2] * a1, b1 = q->A[1] * a0 + q->A[3] * a1;
            a0 = b0;
            a1 = b1;
        }
    }
    /* slacks: the terminal gap they must cover, plus 1; multipliers rho (dual feasible for nu = 0) */
    if (soft)
        for (int j = 0; j < 2; j++) {
            double d = x[2 * Np + j] - xeq[j];
            spv[j] = dmax(d, 0.0) + 1.0;
            smv[j] = dmax(-d, 0.0) + 1.0;
            zp[j] = zm[j] = rho;
        }
    int npairs = 2 * nfree + (soft ? 4 : 0);

    int status = 1, iter = 0;
    double mu = 0.0, dinf = 0.0, pinf = 0.0;
    for (;; iter++) {
        /* residuals: dual (inputs, slacks), primal (terminal rows), complementarity */
        gradient(q, r, wc, nu, rd);
        dinf = 0.0;
        double comp = 0.0, rsum = 0.0; /* rsum: the residuals' sum, so that a NaN among them is seen (dmax
                                        * can drop one) */
        for (int k = 0; k < n; k++) {
            if (q->fixed[k]) {
                rd[k] = 0.0;
                continue;
            }
            rd[k] += zu[k] - zl[k];
            rsum += rd[k];
            dinf = dmax(dinf, fabs(rd[k]));
            comp += gl[k] * zl[k] + gu[k] * zu[k];
        }
        double rdp[2] = {0.0, 0.0}, rdm[2] = {0.0, 0.0}, rc[2];
        for (int j = 0; j < 2; j++) {
            rc[j] = x[2 * Np + j] - xeq[j] - spv[j] + smv[j];
            if (soft) {
                rdp[j] = rho - nu[j] - zp[j];
                rdm[j] = rho + nu[j] - zm[j];
                rsum += rdp[j] + rdm[j];
                dinf = dmax(dinf, dmax(fabs(rdp[j]), fabs(rdm[j])));
                comp += spv[j] * zp[j] + smv[j] * zm[j];
            }
        }
        pinf = dmax(fabs(rc[0]), fabs(rc[1]));
        mu = npairs ? comp / npairs : 0.0;
        if (!isfinite(rsum + rc[0] + rc[1] + dinf + pinf + mu)) {
            status = 2;
            break;
        }
        if (opts[2] != 0.0)
            fprintf(stderr, "lqp %3d  mu %.3e  dual %.3e  primal %.3e\n", iter, mu, dinf, pinf);
        /* converged: dual residual relative to the gradient's scale, terminal rows relative to the target,
         * and the duality gap (the sum of the complementarity products) relative to the objective */
        double f = 0.0;
        for (int i = 0; i < Np; i++) {
            double e = q->C[0] * x[2 * i] + q->C[1] * x[2 * i + 1] - r;
            f += wc * (e * e + q->lam * (u[2 * i] + u[2 * i + 1]));
        }
        if (soft) f += rho * (spv[0] + spv[1] + smv[0] + smv[1]);
        if (dinf <= tol * scale && pinf <= tol * dmax(1.0, fabs(xeq[0]) + fabs(xeq[1]))
            && comp <= tol * dmax(1.0, fabs(f))) {
            status = 0;
            break;
        }
        if (iter >= max_iter) break;
        /* Newton matrix: Sig = zl / gl + zu / gu; the slacks' G^-1 = 1/Sig_p + 1/Sig_m */
        for (int k = 0; k < n; k++) {
            q->igl[k] = q->fixed[k] ? 0.0 : 1.0 / gl[k];
            q->igu[k] = q->fixed[k] ? 0.0 : 1.0 / gu[k];
            q->Sig[k] = zl[k] * q->igl[k] + zu[k] * q->igu[k];
        }
        if (factor(q, wc)) {
            status = 4;
            break;
        }
        /* responses to a unit multiplier on each terminal row: S = Phi (H + Sig)^-1 Phi' */
        double S[4], dx[4];
        sweep(q, 2, q->phi0, q->dphi0, q->phi1, q->dphi1, dx);
        S[0] = -dx[0];
        S[2] = -dx[1];
        S[1] = -dx[2];
        S[3] = -dx[3];
        double Ginv[2] = {0.0, 0.0}, sigp[2] = {1.0, 1.0}, sigm[2] = {1.0, 1.0};
        if (soft)
            for (int j = 0; j < 2; j++) {
                sigp[j] = zp[j] / spv[j];
                sigm[j] = zm[j] / smv[j];
                Ginv[j] = 1.0 / sigp[j] + 1.0 / sigm[j];
            }
        double T[4] = {S[0] + Ginv[0], S[1], S[2], S[3] + Ginv[1]};
        double det = T[0] * T[3] - T[1] * T[2];
        if (!(fabs(det) > 0.0) || !isfinite(det)) {
            status = 4;
            break;
        }
        /* two directions from the same factorisation: the affine one (target 0), Mehrotra's corrector */
        double dnu[2], dsp[2], dsm[2], dzp[2], dzm[2], sigma_mu = 0.0, alpha = 1.0;
        double a_dsp[2] = {0, 0}, a_dsm[2] = {0, 0}, a_dzp[2] = {0, 0}, a_dzm[2] = {0, 0}; /* affine step's */
        for (int pass = 0; pass < 2; pass++) {
            int corr = pass == 1;
            double *du = corr ? q->du : q->dua, *dzl = corr ? q->dzl : q->dzla;
            double *dzu = corr ? q->dzu : q->dzua;
            /* complementarity targets c = sigma mu - g z - (dg dz of the affine step) */
            double *v = q->v;
            for (int k = 0; k < n; k++) {
                if (q->fixed[k]) {
                    v[k] = 0.0;
                    continue;
                }
                double cl = sigma_mu - gl[k] * zl[k] - (corr ? q->dua[k] * q->dzla[k] : 0.0);
                double cu = sigma_mu - gu[k] * zu[k] + (corr ? q->dua[k] * q->dzua[k] : 0.0);
                /* r_U = r_d - c_l / g_l + c_u / g_u */
                v[k] = rd[k] - cl * q->igl[k] + cu * q->igu[k];
                dzl[k] = cl; /* kept until du is known */
                dzu[k] = cu;
            }
            double rsp[2] = {0, 0}, rsm[2] = {0, 0}, csp[2] = {0, 0}, csm[2] = {0, 0}, rt[2];
            for (int j = 0; j < 2; j++) {
                if (soft) {
                    csp[j] = sigma_mu - spv[j] * zp[j] - (corr ? a_dsp[j] * a_dzp[j] : 0.0);
                    csm[j] = sigma_mu - smv[j] * zm[j] - (corr ? a_dsm[j] * a_dzm[j] : 0.0);
                    rsp[j] = rdp[j] - csp[j] / spv[j];
                    rsm[j] = rdm[j] - csm[j] / smv[j];
                    rt[j] = -rc[j] - rsp[j] / sigp[j] + rsm[j] / sigm[j];
                } else {
                    rt[j] = -rc[j];
                }
            }
            double dxN[2];
            sweep(q, 1, v, q->du0, NULL, NULL, dxN);
            /* (S + G^-1) dnu = Phi du0 - rt */
            double e0 = dxN[0] - rt[0], e1 = dxN[1] - rt[1];
            dnu[0] = (T[3] * e0 - T[1] * e1) / det;
            dnu[1] = (T[0] * e1 - T[2] * e0) / det;
            for (int k = 0; k < n; k++) du[k] = q->du0[k] + dnu[0] * q->dphi0[k] + dnu[1] * q->dphi1[k];
            /* the step taken (the corrector's): one step of iterative refinement on the terminal rows, their
             * residual e with the terminal state's actual response to du (du0 and the unit responses
             * combined lose digits when the multipliers' step is large), and the correction
             * (S + G^-1) dnu' = e, which leaves the other Newton equations as they are */
            if (corr) {
                double ex[2];
                response(q, du, ex);
                for (int j = 0; j < 2; j++) {
                    double ds = soft ? (-rsp[j] + dnu[j]) / sigp[j] - (-rsm[j] - dnu[j]) / sigm[j] : 0.0;
                    ex[j] += rc[j] - ds; /* dsp - dsm of the slacks' steps below */
                }
                double c0 = (T[3] * ex[0] - T[1] * ex[1]) / det, c1 = (T[0] * ex[1] - T[2] * ex[0]) / det;
                dnu[0] += c0;
                dnu[1] += c1;
                for (int k = 0; k < n; k++) du[k] += c0 * q->dphi0[k] + c1 * q->dphi1[k];
            }
            /* the largest step to the boundary, capped at 1 for the affine step and at 1 / 0.995 for the
             * corrector's (whose step is 0.995 of it, so a full step is taken where the boundary allows) */
            double amax = corr ? 1.0 / 0.995 : 1.0;
            for (int k = 0; k < n; k++) {
                if (q->fixed[k]) {
                    du[k] = dzl[k] = dzu[k] = 0.0;
                    continue;
                }
                dzl[k] = (dzl[k] - zl[k] * du[k]) * q->igl[k];
                dzu[k] = (dzu[k] + zu[k] * du[k]) * q->igu[k];
                /* a division only where the bound limits the step */
                if (du[k] < 0.0 && gl[k] + amax * du[k] < 0.0) amax = -gl[k] / du[k];
                if (du[k] > 0.0 && gu[k] - amax * du[k] < 0.0) amax = gu[k] / du[k];
            }
            amax = max_step(zl, dzl, n, amax);
            amax = max_step(zu, dzu, n, amax);
            if (soft) {
                for (int j = 0; j < 2; j++) {
                    dsp[j] = (-rsp[j] + dnu[j]) / sigp[j];
                    dsm[j] = (-rsm[j] - dnu[j]) / sigm[j];
                    dzp[j] = (csp[j] - zp[j] * dsp[j]) / spv[j];
                    dzm[j] = (csm[j] - zm[j] * dsm[j]) / smv[j];
                }
                amax = max_step(spv, dsp, 2, amax);
                amax = max_step(smv, dsm, 2, amax);
                amax = max_step(zp, dzp, 2, amax);
                amax = max_step(zm, dzm, 2, amax);
            } else {
                dsp[0] = dsp[1] = dsm[0] = dsm[1] = dzp[0] = dzp[1] = dzm[0] = dzm[1] = 0.0;
            }
            if (!corr) {
                /* mu after the affine step decides the centring: sigma = (mu_aff / mu)^3 */
                double ca = 0.0;
                for (int k = 0; k < n; k++) {
                    if (q->fixed[k]) continue;
                    ca += (gl[k] + amax * du[k]) * (zl[k] + amax * dzl[k])
                          + (gu[k] - amax * du[k]) * (zu[k] + amax * dzu[k]);
                }
                if (soft)
                    for (int j = 0; j < 2; j++) {
                        ca += (spv[j] + amax * dsp[j]) * (zp[j] + amax * dzp[j])
                              + (smv[j] + amax * dsm[j]) * (zm[j] + amax * dzm[j]);
                        a_dsp[j] = dsp[j];
                        a_dsm[j] = dsm[j];
                        a_dzp[j] = dzp[j];
                        a_dzm[j] = dzm[j];
                    }
                double mua = npairs ? ca / npairs : 0.0, ratio = mu > 0.0 ? mua / mu : 0.0;
                sigma_mu = ratio * ratio * ratio * mu;
            } else {
                alpha = dmin(1.0, 0.995 * amax);
            }
        }
        /* the step */
        for (int k = 0; k < n; k++) {
            if (q->fixed[k]) continue;
            u[k] += alpha * q->du[k];
            zl[k] += alpha * q->dzl[k];
            zu[k] += alpha * q->dzu[k];
            /* the gaps are updated by the step, not taken from u: next to a bound u - ulb would lose digits
             * (and could round to 0); the fraction to the boundary keeps them positive */
            gl[k] += alpha * q->du[k];
            gu[k] -= alpha * q->du[k];
        }
        for (int j = 0; j < 2; j++) {
            nu[j] += alpha * dnu[j];
            if (soft) {
                spv[j] += alpha * dsp[j];
                smv[j] += alpha * dsm[j];
                zp[j] += alpha * dzp[j];
                zm[j] += alpha * dzm[j];
            }
        }
        simulate(q, x0, u, x);
    }

    /* outputs: the plan, slacks, multipliers in CasADi's signs (lam_x = z_u - z_l; a fixed input's is minus
     * the Lagrangian's gradient), outputs and costs */
    gradient(q, r, wc, nu, rd);
    /* u and its gaps are updated apart: u can round past a bound by an ulp; the outputs are those of the
     * plan returned */
    for (int k = 0; k < n; k++) u[k] = dmin(dmax(u[k], ulb[k]), uub[k]);
    simulate(q, x0, u, x);
    double stage = 0.0;
    for (int k = 0; k < n; k++) {
        U[k] = u[k];
        lamx[k] = q->fixed[k] ? -rd[k] : zu[k] - zl[k];
        stage += q->lam * u[k];
    }
    for (int j = 0; j < 2; j++) {
        sp[j] = spv[j];
        sm[j] = smv[j];
        lamx[n + j] = soft ? -zp[j] : nu[j] - rho;
        lamx[n + 2 + j] = soft ? -zm[j] : -nu[j] - rho;
        nuo[j] = nu[j];
        xNo[j] = x[2 * Np + j];
    }
    for (int i = 0; i <= Np; i++) {
        yo[i] = q->C[0] * x[2 * i] + q->C[1] * x[2 * i + 1];
        if (i < Np) stage += (yo[i] - r) * (yo[i] - r);
    }
    double penalty = rho * (sp[0] + sp[1] + sm[0] + sm[1]);
    info[0] = wc * stage + penalty;
    info[1] = iter;
    info[2] = mu;
    info[3] = dinf;
    info[4] = pinf;
    info[5] = stage;
    info[6] = penalty;
    return status;
}
