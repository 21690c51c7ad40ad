/* motorbench.dual_kernel: the compiled DualActiveSet.solve (motorbench/dual_active_set.py).
 *
 * The same algorithm, decisions and tolerances as the Python reference (its docstring and code are the
 * specification): the start set is factored with dependent rows removed, phase 1 runs Lawson-Hanson from the start
 * multipliers and then lets the most negative multiplier leave, phase 2 lets the violated row with the largest
 * v_j / M_jj join (a dependent joining row takes pure dual steps first), blocked steps drop the row whose
 * multiplier reaches zero first, and max_steps bounds the working-set changes. Only the arithmetic is done
 * differently: at k <= ~100 working rows the Python path's time is the ~150 numpy/LAPACK calls of a slow step, so
 * here the loops are plain C on the caller's float64 buffers (no numpy headers, no BLAS).
 *
 * The factor U of M_WW (U'U = M_WW, upper triangular) is kept in packed column storage: column c (rows 0..c) at
 * offset c(c+1)/2, so a joining row appends its column (one forward substitution, O(k^2)). The start set is factored
 * right-looking with four pivot rows per trailing update (a start row found dependent is removed and the set
 * factored again, as the Python path does). A leaving row p keeps the columns before it and updates the trailing
 * block by Givens rotations, T'T = U33'U33 + u u' with u = U[p, p+1:], O(t^2) for t rows behind p (the Python path
 * refactors that block, or the whole set when p is in the front half; its whole-set refactor also rejects a pivot
 * below PIVOT_MIN M_jj, which is checked on the updated pivots here). The violations G dz run over G's nonzeros
 * (CSR). Dot products use four partial sums, so results differ from the Python path's (BLAS/LAPACK) by rounding.
 *
 * Problem(M, WT, Gp, Gi, Gx): the fixed data (M (m, m), m >= 1, and WT (m, nz) C-contiguous float64, held; G by rows
 * as CSR indptr (m + 1,), column indices (intp) and values, copied), checked once; initialised once.
 * Problem.solve(b, z_unc, start, row_scale, start_lam, max_steps, tol, pivot_min, kmax, idx, lam, z, dz, violation)
 * -> (k, steps) or None. b, row_scale, violation (m,), z_unc, z, dz (nz,), start (intp, rows in 0..m-1), start_lam
 * (m,) or None, idx (intp) and lam (kmax,), len(start) < kmax <= max(len(start), m) + 1: C-contiguous, the outputs
 * written; the settled set is idx[:k], lam[:k]. None: more than max_steps working-set changes, an infeasible QP, or
 * rounding the Python path also gives up on (a joining row's own multiplier negative, a factor that cannot lose a
 * row, no room for a row).
 *
 * Step(problem, H, h0, Fxa, order, src, slot, twin, lam_tol, soft_f, ns, rho, kmax, pivot_min, das_tol, tol): the
 * constrained QP's exact step (ConstrainedTrackingQP._exact, _vertex, _certify_rows in constrained_qp.py and
 * kkt.check_kkt_rows: that Python code is the specification) on a Problem's M, WT and G; its data copied and
 * checked once (a twin row's entries on U must be the row's negated). Step.solve(u_unc, xa, start, start_lam,
 * prev_idx, prev_lam, prev_vertex, max_steps, tries, z, lam, idx, lamk, report) -> (path, k, iterations) or None:
 * h = h0 + Fxa xa, the row scales and q; the vertex try (the previous vertex shifted, or a start with one row per
 * slot): forward and back substitution on G's CSR rows in sample order; else the dual active set (das_solve) from
 * the start (the previous set shifted, or the rows u_unc violates) with the shifted multipliers; then the
 * wrong-sign test and check_kkt_rows' residuals and verdict. Path 1 (vertex) or 2 (dual); z, the multipliers
 * scattered (lam, m) and on the rows idx[:k] (lamk), the four residuals written. Step.certify(...) exposes the
 * certificate alone (for tests).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

typedef Py_ssize_t idx_t;

#define COL(c) ((c) * ((c) + 1) / 2)

/* The interface version motorbench.dual_active_set checks (its KERNEL_ABI): raise both with any change of Problem's
 * or solve's arguments, results or meaning, so that a module built from an older source is not used. */
#define DUAL_KERNEL_ABI 2
/* the SHA-256 of this file, passed by setup.py (tests/test_dual_active_set.py compares it with the checkout's) */
#ifndef DUAL_KERNEL_SOURCE_SHA256
#define DUAL_KERNEL_SOURCE_SHA256 unknown
#endif
#define STR_(x) #x
#define STR(x) STR_(x)

/* ---------------------------------------------------------------------------------------------------------- */
/* small dense kernels                                                                                          */

static double dot(const double *a, const double *b, idx_t n)
{
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    idx_t i = 0;
    for (; i + 4 <= n; i += 4) {
        s0 += a[i] * b[i];
        s1 += a[i + 1] * b[i + 1];
        s2 += a[i + 2] * b[i + 2];
        s3 += a[i + 3] * b[i + 3];
    }
    for (; i < n; i++)
        s0 += a[i] * b[i];
    return (s0 + s2) + (s1 + s3);
}

/* U' x = x in place (U: the first k columns of the packed factor) */
static void solve_ut(const double *ap, double *x, idx_t k)
{
    for (idx_t i = 0; i < k; i++) {
        const double *col = ap + COL(i);
        x[i] = (x[i] - dot(col, x, i)) / col[i];
    }
}

/* U x = x in place */
static void solve_u(const double *ap, double *x, idx_t k)
{
    for (idx_t i = k - 1; i >= 0; i--) {
        const double *col = ap + COL(i);
        double xi = x[i] / col[i];
        x[i] = xi;
        for (idx_t l = 0; l < i; l++)
            x[l] -= xi * col[l];
    }
}

/* numpy's min/max propagate NaN; argmin/argmax return the first NaN if there is one, else the first extremum */
static double vmin(const double *x, idx_t n)
{
    double v = INFINITY;
    for (idx_t i = 0; i < n; i++) {
        if (x[i] != x[i])
            return x[i];
        if (x[i] < v)
            v = x[i];
    }
    return v;
}

static double vmax(const double *x, idx_t n)
{
    double v = -INFINITY;
    for (idx_t i = 0; i < n; i++) {
        if (x[i] != x[i])
            return x[i];
        if (x[i] > v)
            v = x[i];
    }
    return v;
}

static idx_t argmin(const double *x, idx_t n)
{
    idx_t best = 0;
    for (idx_t i = 0; i < n; i++) {
        if (x[i] != x[i])
            return i;
        if (x[i] < x[best])
            best = i;
    }
    return best;
}

/* ---------------------------------------------------------------------------------------------------------- */
/* the solver's state                                                                                           */

typedef struct {
    const double *M, *WT, *Gx, *b, *rs;
    const idx_t *Gp, *Gi; /* G by rows (CSR) */
    idx_t m, nz, kmax;
    double pivot_min;
    double *ap;   /* packed factor, kmax columns */
    idx_t *ib;    /* working rows in the factor's order */
    double *lb;   /* multipliers a Lawson-Hanson step starts from */
    double *cs, *sn; /* Givens rotations of a drop */
    char *inw;    /* membership of the working set */
} Das;

static inline double diag_of(const Das *s, idx_t j) { return s->M[j * s->m + j]; }

/* the column for row j against the first k working rows: r = U'^-1 M[W, j] written to r; returns d2 = M_jj - r'r
 * (the squared pivot it would join with) */
static double border(const Das *s, idx_t j, idx_t k, double *r)
{
    const double *Mj = s->M + j * s->m;
    for (idx_t i = 0; i < k; i++)
        r[i] = Mj[s->ib[i]];
    solve_ut(s->ap, r, k);
    return Mj[j] - dot(r, r, k);
}

/* one pivot row q of the right-looking factor on the row-major upper work matrix A (k x k): A[q, q:] becomes U's
 * row q and rows q+1..last of A (columns >= their own) lose its rank-one term. 0: the pivot is not positive */
static int pivot_row(double *A, idx_t k, idx_t q, idx_t last)
{
    double *Rq = A + q * k;
    double d2 = Rq[q];
    if (!(d2 > 0.0))
        return 0;
    double u = sqrt(d2);
    Rq[q] = u;
    for (idx_t c = q + 1; c < k; c++)
        Rq[c] /= u;
    for (idx_t i = q + 1; i < last; i++) {
        double f = Rq[i];
        double *Ri = A + i * k;
        for (idx_t c = i; c < k; c++)
            Ri[c] -= f * Rq[c];
    }
    return 1;
}

/* factor M[ib[:k], ib[:k]] into the packed buffer (A: k*k work). -1, or the first row that depends on the rows before
 * it as DualActiveSet.factor decides: the first column whose squared pivot is not positive (LAPACK potrf's
 * failure), else the first whose pivot^2 <= pivot_min M_jj. Right-looking, four pivot rows per trailing update. */
static idx_t factor(Das *s, idx_t k, double *A)
{
    const idx_t m = s->m;
    for (idx_t r = 0; r < k; r++) {
        const double *Mr = s->M + s->ib[r] * m;
        double *Ar = A + r * k;
        for (idx_t c = r; c < k; c++)
            Ar[c] = Mr[s->ib[c]];
    }
    idx_t j = 0;
    for (; j + 4 <= k; j += 4) {
        for (idx_t q = j; q < j + 4; q++)
            if (!pivot_row(A, k, q, j + 4))
                return q;
        const double *R0 = A + j * k, *R1 = R0 + k, *R2 = R1 + k, *R3 = R2 + k;
        for (idx_t i = j + 4; i < k; i++) {
            double f0 = R0[i], f1 = R1[i], f2 = R2[i], f3 = R3[i];
            double *Ri = A + i * k;
            for (idx_t c = i; c < k; c++)
                Ri[c] -= (f0 * R0[c] + f1 * R1[c]) + (f2 * R2[c] + f3 * R3[c]);
        }
    }
    for (; j < k; j++)
        if (!pivot_row(A, k, j, k))
            return j;
    idx_t small = -1;
    for (idx_t c = 0; c < k; c++) {
        double *col = s->ap + COL(c);
        for (idx_t r = 0; r <= c; r++)
            col[r] = A[r * k + c];
        double u = col[c];
        if (small < 0 && u * u <= s->pivot_min * diag_of(s, s->ib[c]))
            small = c;
    }
    return small;
}

/* remove working row p from the factor of k1 + 1 rows (ib already without it): columns before p stay, the later
 * ones move one to the left keeping their rows above p, and the trailing block becomes T with
 * T'T = U33'U33 + u u' (Givens rotations). `check`: also reject a new pivot^2 <= pivot_min M_jj, as the Python
 * path's full refactor does. In exact arithmetic that cannot happen (removing a row only raises the later rows'
 * pivots, and every working row passed the test when it joined or was factored), so it rejects only a pivot that
 * sat at the threshold and rounding lowered; kept so that both paths give up on the same factors. 0 if the factor
 * cannot lose the row. */
static int drop(Das *s, idx_t k1, idx_t p, int check)
{
    idx_t t = k1 - p;
    double *ap = s->ap, *cs = s->cs, *sn = s->sn;
    for (idx_t c = 0; c < t; c++) {
        idx_t dst = COL(p + c), src = COL(p + 1 + c);
        double x = ap[src + p]; /* u[c] */
        memmove(ap + dst, ap + src, (size_t)p * sizeof(double));
        const double *old = ap + src + p + 1; /* U33[0..c, c], not yet overwritten */
        double *nw = ap + dst + p;
        for (idx_t i = 0; i < c; i++) {
            double a = old[i];
            nw[i] = cs[i] * a + sn[i] * x;
            x = cs[i] * x - sn[i] * a;
        }
        double a = old[c];
        double r = hypot(a, x);
        if (!(r > 0.0))
            return 0;
        cs[c] = a / r;
        sn[c] = x / r;
        nw[c] = r;
    }
    if (check) {
        for (idx_t c = p; c < k1; c++) {
            double u = ap[COL(c) + c];
            if (u * u <= s->pivot_min * diag_of(s, s->ib[c]))
                return 0;
        }
    }
    return 1;
}

/* the Python path refactors M[idx, idx] (with its pivot test) when the leaving row is in the front half */
static int drop_row(Das *s, idx_t k1, idx_t p)
{
    idx_t t = k1 - p;
    return drop(s, k1, p, 2 * t > k1 + 1);
}

/* M_WW x = b_W for the k working rows */
static void solve_w(Das *s, idx_t k, double *x)
{
    for (idx_t i = 0; i < k; i++)
        x[i] = s->b[s->ib[i]];
    solve_ut(s->ap, x, k);
    solve_u(s->ap, x, k);
}

/* Lawson-Hanson's blocked step from lb[:k] towards trial (some entry negative): the first multiplier to reach zero
 * leaves. 0 if the factor cannot lose the row (or no entry is negative: NaN). */
static int blocked_step(Das *s, idx_t k, const double *trial)
{
    double *lb = s->lb;
    idx_t p = -1;
    double t = 0.0;
    for (idx_t i = 0; i < k; i++) { /* numpy's argmin over the negative entries' ratios: the first NaN or minimum */
        if (!(trial[i] < 0.0))
            continue;
        double ratio = lb[i] / (lb[i] - trial[i]);
        if (p < 0 || ratio < t || ratio != ratio) {
            p = i;
            t = ratio;
            if (ratio != ratio)
                break;
        }
    }
    if (p < 0)
        return 0;
    for (idx_t i = 0; i < k; i++)
        lb[i] += t * (trial[i] - lb[i]);
    memmove(lb + p, lb + p + 1, (size_t)(k - 1 - p) * sizeof(double));
    s->inw[s->ib[p]] = 0;
    memmove(s->ib + p, s->ib + p + 1, (size_t)(k - 1 - p) * sizeof(idx_t));
    return drop_row(s, k - 1, p);
}

enum { SETTLED = 0, GAVE_UP = 1 };

/* the solve (lam, trial: workspace); SETTLED with idx_out[:k], lam_out[:k], dz, z, v written, k and steps out */
static int das_solve(Das *s, const idx_t *start, idx_t n0, const double *start_lam, long max_steps, double tol,
                     const double *z_unc, double *lam, double *trial, double *lam_out, idx_t *idx_out, double *r,
                     double *d, double *dz, double *v, double *z, double *work, idx_t *k_out, long *steps_out)
{
    const idx_t m = s->m, nz = s->nz;
    idx_t *ib = s->ib;
    double *lb = s->lb;
    char *inw = s->inw;
    long steps = 0;
    idx_t k = n0;
    memcpy(ib, start, (size_t)n0 * sizeof(idx_t));
    /* factor the start set, dropping rows that depend on earlier ones */
    for (;;) {
        idx_t bad = k ? factor(s, k, work) : -1;
        if (bad < 0)
            break;
        if (++steps > max_steps)
            return GAVE_UP;
        memmove(ib + bad, ib + bad + 1, (size_t)(k - 1 - bad) * sizeof(idx_t));
        k--;
    }
    memset(inw, 0, (size_t)m);
    for (idx_t i = 0; i < k; i++)
        inw[ib[i]] = 1;
    solve_w(s, k, lam);
    /* phase 1: non-negative multipliers; Lawson-Hanson from the caller's multipliers */
    if (start_lam != NULL && k) {
        for (idx_t i = 0; i < k; i++) {
            double x = start_lam[ib[i]];
            lb[i] = (x >= 0.0 || x != x) ? x : 0.0; /* np.maximum(x, 0) */
        }
        while (k && vmin(lam, k) < 0.0) {
            if (++steps > max_steps)
                return GAVE_UP;
            if (!blocked_step(s, k, lam))
                return GAVE_UP;
            k--;
            solve_w(s, k, lam);
        }
    }
    /* then the most negative leaves, one at a time */
    while (k && vmin(lam, k) < 0.0) {
        if (++steps > max_steps)
            return GAVE_UP;
        idx_t p = argmin(lam, k);
        inw[ib[p]] = 0;
        memmove(ib + p, ib + p + 1, (size_t)(k - 1 - p) * sizeof(idx_t));
        k--;
        if (!drop_row(s, k, p))
            return GAVE_UP;
        solve_w(s, k, lam);
    }
    /* phase 2: the row whose violation alone would take the largest multiplier (v_j / M_jj) joins */
    for (;;) {
        memset(dz, 0, (size_t)nz * sizeof(double));
        for (idx_t i = 0; i < k; i++) {
            const double *w = s->WT + ib[i] * nz;
            double li = lam[i];
            for (idx_t c = 0; c < nz; c++)
                dz[c] += li * w[c];
        }
        for (idx_t i = 0; i < m; i++) { /* (G z - h) / row_scale = (b - G dz) / row_scale */
            double g0 = 0.0, g1 = 0.0, g2 = 0.0, g3 = 0.0; /* four partial sums: no chain of dependent adds */
            idx_t l = s->Gp[i], end = s->Gp[i + 1];
            for (; l + 4 <= end; l += 4) {
                g0 += s->Gx[l] * dz[s->Gi[l]];
                g1 += s->Gx[l + 1] * dz[s->Gi[l + 1]];
                g2 += s->Gx[l + 2] * dz[s->Gi[l + 2]];
                g3 += s->Gx[l + 3] * dz[s->Gi[l + 3]];
            }
            for (; l < end; l++)
                g0 += s->Gx[l] * dz[s->Gi[l]];
            v[i] = (s->b[i] - ((g0 + g2) + (g1 + g3))) / s->rs[i];
        }
        if (!(vmax(v, m) > tol)) {
            for (idx_t c = 0; c < nz; c++)
                z[c] = z_unc[c] - dz[c];
            memcpy(lam_out, lam, (size_t)k * sizeof(double));
            memcpy(idx_out, ib, (size_t)k * sizeof(idx_t));
            *k_out = k;
            *steps_out = steps;
            return SETTLED;
        }
        idx_t j = 0;
        double best = 0.0;
        for (idx_t i = 0; i < m; i++) { /* argmax of v_i row_scale_i / M_ii (0 where M_ii <= 0) */
            double dg = diag_of(s, i);
            double sel = s->rs[i] * (dg > 0.0 ? 1.0 / dg : 0.0);
            double w = v[i] * sel;
            if (w != w) {
                j = i;
                break;
            }
            if (i == 0 || w > best) {
                j = i;
                best = w;
            }
        }
        if (inw[j] || !(v[j] > tol)) { /* a working row's own residual, or a row within tol, scored highest */
            j = -1;
            for (idx_t i = 0; i < m; i++) {
                if (inw[i])
                    continue;
                if (v[i] != v[i]) {
                    j = i;
                    break;
                }
                if (j < 0 || v[i] > v[j])
                    j = i;
            }
            if (j < 0)
                j = 0; /* every row working: numpy's argmax of all -inf */
        }
        double lam_j = 0.0, d2;
        for (;;) { /* join j (after pure dual steps if it depends on the working rows) */
            if (++steps > max_steps)
                return GAVE_UP;
            double dj = diag_of(s, j);
            d2 = k ? border(s, j, k, r) : dj;
            if (d2 > s->pivot_min * dj)
                break;
            if (k == 0)
                return GAVE_UP; /* a zero row violated: infeasible */
            /* dependent: lambda_W(t) = lambda_W - t d, lambda_j = lam_j + t, until a working multiplier is zero */
            memcpy(d, r, (size_t)k * sizeof(double));
            solve_u(s->ap, d, k);
            idx_t p = -1;
            double t = 0.0;
            for (idx_t i = 0; i < k; i++) {
                if (!(d[i] > 0.0))
                    continue;
                double ratio = lam[i] / d[i];
                if (p < 0 || ratio < t || ratio != ratio) {
                    p = i;
                    t = ratio;
                    if (ratio != ratio)
                        break;
                }
            }
            if (p < 0)
                return GAVE_UP; /* the dual is unbounded: infeasible QP */
            for (idx_t i = 0; i < k; i++)
                lam[i] -= t * d[i];
            lam_j += t;
            memmove(lam + p, lam + p + 1, (size_t)(k - 1 - p) * sizeof(double));
            inw[ib[p]] = 0;
            memmove(ib + p, ib + p + 1, (size_t)(k - 1 - p) * sizeof(idx_t));
            k--;
            if (!drop_row(s, k, p))
                return GAVE_UP;
        }
        if (k >= s->kmax)
            return GAVE_UP;
        double *col = s->ap + COL(k);
        memcpy(col, r, (size_t)k * sizeof(double));
        col[k] = sqrt(d2);
        ib[k] = j;
        inw[j] = 1;
        k++;
        memcpy(lb, lam, (size_t)(k - 1) * sizeof(double));
        lb[k - 1] = lam_j;
        solve_w(s, k, trial);
        for (;;) { /* Lawson-Hanson: step towards the trial until a multiplier reaches zero */
            if (!k || vmin(trial, k) >= 0.0) {
                double *tmp = lam;
                lam = trial;
                trial = tmp;
                break;
            }
            if (ib[k - 1] == j && trial[k - 1] < 0.0 && lb[k - 1] <= 0.0)
                return GAVE_UP; /* the joining row's own multiplier negative: rounding */
            if (++steps > max_steps)
                return GAVE_UP;
            if (!blocked_step(s, k, trial))
                return GAVE_UP;
            k--;
            solve_w(s, k, trial);
        }
    }
}

/* ---------------------------------------------------------------------------------------------------------- */
/* the Python entry point                                                                                       */

typedef struct {
    Py_buffer view;
    int held;
} Buf;

static int get(PyObject *obj, Buf *buf, const char *name, int writable, int integer, idx_t n)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &buf->view, flags) < 0)
        return -1;
    buf->held = 1;
    const char *f = buf->view.format ? buf->view.format : "B";
    if (*f == '@' || *f == '=')
        f++;
    int ok;
    if (integer)
        ok = buf->view.itemsize == (Py_ssize_t)sizeof(idx_t) && (f[0] == 'l' || f[0] == 'q' || f[0] == 'n') &&
             f[1] == '\0';
    else
        ok = buf->view.itemsize == (Py_ssize_t)sizeof(double) && f[0] == 'd' && f[1] == '\0';
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "dual_kernel: %s must hold %s", name, integer ? "intp" : "float64");
        return -1;
    }
    if (n >= 0 && buf->view.len / buf->view.itemsize != n) {
        PyErr_Format(PyExc_ValueError, "dual_kernel: %s has %zd entries, needs %zd", name,
                     buf->view.len / buf->view.itemsize, n);
        return -1;
    }
    return 0;
}

static void release(Buf *b, int n)
{
    for (int i = 0; i < n; i++)
        if (b[i].held) {
            PyBuffer_Release(&b[i].view);
            b[i].held = 0;
        }
}

/* Problem(M, WT, Gp, Gi, Gx): the fixed data of one DualActiveSet (G by rows: indptr, column indices, values),
 * checked once. M and WT stay the caller's buffers, held (their memory lives, and cannot be resized, as long as the
 * Problem does; only their values are read, at rows and columns checked here and in solve). G's CSR arrays are
 * copied into memory the Problem owns: their indices are used as addresses, so no later change by the caller may
 * reach them. An object is initialised once: a second __init__ is refused (a solve may be running on the first
 * one's data without the GIL), and a failed one leaves it uninitialised. */
typedef struct {
    PyObject_HEAD
    Buf data[2]; /* M, WT */
    double *Gx;  /* the copies, one block owned by the Problem: Gx, then Gp and Gi */
    idx_t *Gp, *Gi;
    idx_t m, nz;
    int ready;
} Problem;

static void Problem_dealloc(Problem *self)
{
    release(self->data, 2);
    PyMem_Free(self->Gx);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* one dual solve's state on a Problem's data: the workspace (the packed factor, the start factor's n0 x n0 matrix:
 * only the start set is factored whole, lb, lam, trial, r, d, the rotations; ib, inw) in one block, returned for
 * PyMem_Free; NULL with MemoryError set. Sizes checked in floating point first: no overflow */
typedef struct {
    double *work, *lam, *trial, *r, *d;
} DasWork;

/* the bytes of one dual solve's workspace, or 0 if that is more than a Py_ssize_t */
static size_t das_bytes(idx_t kmax, idx_t n0, idx_t m)
{
    double need = (0.5 * (double)kmax * ((double)kmax + 1.0) + (double)n0 * (double)n0 + 7.0 * (double)kmax) *
                  (double)sizeof(double) + (double)kmax * (double)sizeof(idx_t) + (double)m;
    if (need > (double)PY_SSIZE_T_MAX)
        return 0;
    size_t nd = (size_t)COL(kmax) + (size_t)n0 * (size_t)n0 + 7 * (size_t)kmax;
    return nd * sizeof(double) + (size_t)kmax * sizeof(idx_t) + (size_t)m;
}

/* wire the state of one dual solve on a Problem's data into mem (das_bytes of it) */
static void das_wire(Das *s, const Problem *self, const double *b, const double *rs, idx_t kmax, idx_t n0,
                     double pivot_min, DasWork *dw, void *mem)
{
    const idx_t m = self->m;
    double *w = (double *)mem;
    s->M = (const double *)self->data[0].view.buf;
    s->WT = (const double *)self->data[1].view.buf;
    s->Gp = self->Gp;
    s->Gi = self->Gi;
    s->Gx = self->Gx;
    s->b = b;
    s->rs = rs;
    s->m = m;
    s->nz = self->nz;
    s->kmax = kmax;
    s->pivot_min = pivot_min;
    s->ap = w;
    w += COL(kmax);
    dw->work = w;
    w += n0 * n0;
    s->lb = w;
    w += kmax;
    dw->lam = w;
    w += kmax;
    dw->trial = w;
    w += kmax;
    dw->r = w;
    w += kmax;
    dw->d = w;
    w += kmax;
    s->cs = w;
    w += kmax;
    s->sn = w;
    w += kmax;
    s->ib = (idx_t *)w;
    s->inw = (char *)(s->ib + kmax);
}

static int Problem_init(Problem *self, PyObject *args, PyObject *kwds)
{
    PyObject *M, *WT, *Gp, *Gi, *Gx;
    static char *names[] = {"M", "WT", "Gp", "Gi", "Gx", NULL};
    static const char *again = "dual_kernel.Problem is already initialised (make a new one)";
    if (self->ready) {
        PyErr_SetString(PyExc_TypeError, again);
        return -1;
    }
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOO", names, &M, &WT, &Gp, &Gi, &Gx))
        return -1;
    Buf B[5];
    memset(B, 0, sizeof(B));
    char *mem = NULL;
    int rc = -1;
    if (get(M, &B[0], "M", 0, 0, -1) < 0 || get(WT, &B[1], "WT", 0, 0, -1) < 0)
        goto done;
    if (B[0].view.ndim != 2 || B[0].view.shape[0] != B[0].view.shape[1] || B[0].view.shape[0] < 1 ||
        B[1].view.ndim != 2 || B[1].view.shape[0] != B[0].view.shape[0]) {
        PyErr_SetString(PyExc_ValueError, "dual_kernel.Problem: M must be (m, m) with m >= 1 and WT (m, nz)");
        goto done;
    }
    idx_t m = B[0].view.shape[0], nz = B[1].view.shape[1];
    if (get(Gp, &B[2], "Gp", 0, 1, m + 1) < 0 || get(Gi, &B[3], "Gi", 0, 1, -1) < 0)
        goto done;
    idx_t nnz = B[3].view.len / B[3].view.itemsize;
    if (get(Gx, &B[4], "Gx", 0, 0, nnz) < 0)
        goto done;
    /* the copies (doubles first: aligned for both types), checked after copying */
    size_t nx = (size_t)nnz * sizeof(double), np_ = (size_t)(m + 1) * sizeof(idx_t);
    mem = PyMem_Malloc(nx + np_ + (size_t)nnz * sizeof(idx_t));
    if (mem == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    double *x = (double *)mem;
    idx_t *p = (idx_t *)(mem + nx), *ci = (idx_t *)(mem + nx + np_);
    memcpy(x, B[4].view.buf, nx);
    memcpy(p, B[2].view.buf, np_);
    memcpy(ci, B[3].view.buf, (size_t)nnz * sizeof(idx_t));
    int ok = p[0] == 0 && p[m] == nnz;
    for (idx_t i = 0; ok && i < m; i++)
        ok = p[i] <= p[i + 1];
    for (idx_t l = 0; ok && l < nnz; l++)
        ok = ci[l] >= 0 && ci[l] < nz;
    if (!ok) {
        PyErr_SetString(PyExc_ValueError, "dual_kernel.Problem: (Gp, Gi) is not a CSR structure of m rows, nz columns");
        goto done;
    }
    if (self->ready) { /* another thread's __init__ of this object finished while a buffer was taken */
        PyErr_SetString(PyExc_TypeError, again);
        goto done;
    }
    self->data[0] = B[0];
    self->data[1] = B[1];
    B[0].held = B[1].held = 0;
    self->Gx = x;
    self->Gp = p;
    self->Gi = ci;
    mem = NULL;
    self->m = m;
    self->nz = nz;
    self->ready = 1;
    rc = 0;
done:
    release(B, 5);
    PyMem_Free(mem);
    return rc;
}

static PyObject *Problem_solve(Problem *self, PyObject *const *args, Py_ssize_t nargs)
{
    enum { NARGS = 14 };
    if (nargs != NARGS) {
        PyErr_Format(PyExc_TypeError, "Problem.solve takes %d arguments (%zd given)", NARGS, nargs);
        return NULL;
    }
    if (!self->ready) {
        PyErr_SetString(PyExc_ValueError, "dual_kernel.Problem is not initialised");
        return NULL;
    }
    const idx_t m = self->m, nz = self->nz;
    long max_steps = PyLong_AsLong(args[5]);
    if (max_steps == -1 && PyErr_Occurred())
        return NULL;
    double tol = PyFloat_AsDouble(args[6]);
    if (tol == -1.0 && PyErr_Occurred())
        return NULL;
    double pivot_min = PyFloat_AsDouble(args[7]);
    if (pivot_min == -1.0 && PyErr_Occurred())
        return NULL;
    Py_ssize_t kmax = PyLong_AsSsize_t(args[8]);
    if (kmax == -1 && PyErr_Occurred())
        return NULL;
    Buf B[10];
    memset(B, 0, sizeof(B));
    PyObject *result = NULL;
    void *mem = NULL;
    /* b, z_unc, start, row_scale, start_lam | idx, lam, z, dz, violation */
    if (get(args[0], &B[0], "b", 0, 0, m) < 0 || get(args[1], &B[1], "z_unc", 0, 0, nz) < 0 ||
        get(args[2], &B[2], "start", 0, 1, -1) < 0 || get(args[3], &B[3], "row_scale", 0, 0, m) < 0 ||
        (args[4] != Py_None && get(args[4], &B[4], "start_lam", 0, 0, m) < 0))
        goto done;
    idx_t n0 = B[2].view.len / B[2].view.itemsize;
    /* room for the start set and one more row; at most for every row once (or the start set) and one more */
    idx_t kcap = (n0 > m ? n0 : m) + 1;
    if (kmax < n0 + 1 || kmax > kcap) {
        PyErr_Format(PyExc_ValueError, "dual_kernel: kmax %zd must exceed the start set's size %zd and be at most "
                     "max(that size, m) + 1 = %zd", kmax, n0, kcap);
        goto done;
    }
    if (get(args[9], &B[5], "idx", 1, 1, kmax) < 0 || get(args[10], &B[6], "lam", 1, 0, kmax) < 0 ||
        get(args[11], &B[7], "z", 1, 0, nz) < 0 || get(args[12], &B[8], "dz", 1, 0, nz) < 0 ||
        get(args[13], &B[9], "violation", 1, 0, m) < 0)
        goto done;
    const idx_t *start = (const idx_t *)B[2].view.buf;
    for (idx_t i = 0; i < n0; i++) {
        if (start[i] < 0 || start[i] >= m) {
            PyErr_Format(PyExc_IndexError, "dual_kernel: start row %zd out of range for %zd rows", start[i], m);
            goto done;
        }
    }
    DasWork dw;
    Das s;
    size_t bytes = das_bytes(kmax, n0, m);
    mem = bytes ? PyMem_Malloc(bytes) : NULL;
    if (mem == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    das_wire(&s, self, (const double *)B[0].view.buf, (const double *)B[3].view.buf, kmax, n0, pivot_min, &dw, mem);
    idx_t k = 0;
    long steps = 0;
    int got;
    const double *start_lam = args[4] != Py_None ? (const double *)B[4].view.buf : NULL;
    Py_BEGIN_ALLOW_THREADS
    got = das_solve(&s, start, n0, start_lam, max_steps, tol, (const double *)B[1].view.buf, dw.lam, dw.trial,
                    (double *)B[6].view.buf, (idx_t *)B[5].view.buf, dw.r, dw.d, (double *)B[8].view.buf,
                    (double *)B[9].view.buf, (double *)B[7].view.buf, dw.work, &k, &steps);
    Py_END_ALLOW_THREADS
    if (got == SETTLED)
        result = Py_BuildValue("(nl)", k, steps);
    else
        result = Py_NewRef(Py_None);
done:
    release(B, 10);
    PyMem_Free(mem);
    return result;
}

static PyMethodDef Problem_methods[] = {
    {"solve", (PyCFunction)(void (*)(void))Problem_solve, METH_FASTCALL,
     "solve(b, z_unc, start, row_scale, start_lam, max_steps, tol, pivot_min, kmax, idx, lam, z, dz, violation) "
     "-> (k, steps) or None: DualActiveSet.solve's algorithm (motorbench/dual_active_set.py); the settled set is "
     "idx[:k] with multipliers lam[:k]"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject ProblemType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "motorbench.dual_kernel.Problem",
    .tp_doc = "Problem(M, WT, Gp, Gi, Gx): a DualActiveSet's fixed data (G by rows: CSR indptr, indices, values)",
    .tp_basicsize = sizeof(Problem),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Problem_init,
    .tp_dealloc = (destructor)Problem_dealloc,
    .tp_methods = Problem_methods,
};

/* ---------------------------------------------------------------------------------------------------------- */
/* the exact step of the constrained QP (ConstrainedTrackingQP._exact, _vertex and _certify_rows in
 * motorbench/constrained_qp.py, check_kkt_rows in motorbench/kkt.py: the Python code is the specification)     */

/* Python's max(a, b): a unless b is greater (so a NaN first stays, as in the reference's max(float(...), ...)) */
static inline double pymax(double a, double b) { return b > a ? b : a; }

typedef struct {
    PyObject_HEAD
    Problem *problem; /* M, WT and G (CSR) of the dual: a reference held */
    double *H;        /* the plan's Hessian (N, N), then h0 (m), Fxa (m, na), lam_tol (m), soft_f (m): copies */
    double *h0, *Fxa, *lam_tol, *soft_f;
    idx_t *order, *src, *slot; /* the factor's order, the warm start's source row, the vertex slot: copies */
    idx_t *twin;  /* an earlier row whose entries on U are this row's negated (-1: none): one dot serves both */
    idx_t *ufirst, *ulen; /* a row's entries on U: columns ufirst.. of ulen entries, first in its CSR row (-1: not so) */
    idx_t N, ns, na, kmax;
    double rho, pivot_min, das_tol, tol[4]; /* tol: KKT primal, dual, stationarity, complementarity */
    void *mem;
    int ready;
} Step;

static void Step_dealloc(Step *self)
{
    Py_XDECREF(self->problem);
    PyMem_Free(self->mem);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* y = A x for A (n, n) row-major */
static void matvec(const double *A, const double *x, double *y, idx_t n)
{
    for (idx_t i = 0; i < n; i++)
        y[i] = dot(A + i * n, x, n);
}

/* G_i,U x: row i's entries on the plan's columns (a run of columns, or any) */
static double row_u(const Step *S, idx_t i, const double *x)
{
    const Problem *P = S->problem;
    idx_t len = S->ulen[i], l = P->Gp[i], end = P->Gp[i + 1];
    if (len >= 0)
        return dot(P->Gx + l, x + S->ufirst[i], len);
    double g = 0.0;
    for (; l < end; l++)
        if (P->Gi[l] < S->N)
            g += P->Gx[l] * x[P->Gi[l]];
    return g;
}

/* G_i,S x: row i's entries on the slacks' columns */
static double row_s(const Step *S, idx_t i, const double *x)
{
    const Problem *P = S->problem;
    idx_t l = P->Gp[i], end = P->Gp[i + 1];
    double g = 0.0;
    if (S->ulen[i] >= 0)
        l += S->ulen[i];
    for (; l < end; l++)
        if (P->Gi[l] >= S->N)
            g += P->Gx[l] * x[P->Gi[l]];
    return g;
}

/* g = G_U x on every row; a twin row is its twin's negation (exactly: the same products, negated) */
static void rows_u(const Step *S, const double *x, double *g)
{
    const idx_t m = S->problem->m;
    for (idx_t i = 0; i < m; i++)
        g[i] = S->twin[i] >= 0 ? -g[S->twin[i]] : row_u(S, i, x);
}

/* _vertex: the rows sel[:N] in sample order (sel[N]: the slack's bound when there is one slack) on U form a lower
 * triangular G_A (row j involves u(0..j); entries right of the diagonal are not read, as LAPACK's trtrs reads one
 * triangle), so G_A u = h_A and G_A' lambda = H (u_unc - u) = -(q_U + H u) are a forward and a back substitution on
 * G's CSR rows. Writes z = [u; 0], lamk (N + ns), the violations v = (G z - h) / rs on every row and the
 * stationarity terms (rows H_z z, q, G' lambda of 3 x nz); the slack's bound takes rho - (the soft rows'
 * multipliers). 0 if a diagonal entry is zero (trtrs' failure). dg: N doubles of workspace. */
static int vertex(const Step *S, const idx_t *sel, const double *h, const double *rs, const double *q, double *z,
                  double *lamk, double *v, double *terms, double *dg)
{
    const Problem *P = S->problem;
    const idx_t N = S->N, nz = N + S->ns, m = P->m;
    const idx_t *Gp = P->Gp, *Gi = P->Gi;
    const double *Gx = P->Gx;
    double *u = z;
    for (idx_t j = 0; j < N; j++) {
        idx_t r = sel[j], f = S->ufirst[r], len = S->ulen[r];
        double acc = 0.0, d = 0.0;
        if (len >= 0) { /* a run of columns f..f+len-1: the diagonal at column j, the dot over the columns before */
            if (f <= j && j < f + len) {
                acc = dot(Gx + Gp[r], u + f, j - f);
                d = Gx[Gp[r] + j - f];
            }
        } else {
            for (idx_t l = Gp[r]; l < Gp[r + 1]; l++) {
                idx_t c = Gi[l];
                if (c < j)
                    acc += Gx[l] * u[c];
                else if (c == j)
                    d = Gx[l];
            }
        }
        if (d == 0.0)
            return 0;
        dg[j] = d;
        u[j] = (h[r] - acc) / d;
    }
    double *Hu = terms, *Gl = terms + 2 * nz;
    matvec(S->H, u, Hu, N);
    memcpy(terms + nz, q, (size_t)nz * sizeof(double));
    for (idx_t j = 0; j < N; j++)
        lamk[j] = -(q[j] + Hu[j]);
    for (idx_t j = N - 1; j >= 0; j--) { /* G_A' lambda = rhs, column by column of G_A' (row by row of G_A) */
        idx_t r = sel[j], f = S->ufirst[r], len = S->ulen[r];
        double lj = lamk[j] / dg[j];
        lamk[j] = lj;
        if (len >= 0) {
            const double *g = Gx + Gp[r];
            for (idx_t c = f; c < j; c++)
                lamk[c] -= g[c - f] * lj;
        } else {
            for (idx_t l = Gp[r]; l < Gp[r + 1]; l++)
                if (Gi[l] < j)
                    lamk[Gi[l]] -= Gx[l] * lj;
        }
    }
    memset(Gl, 0, (size_t)nz * sizeof(double));
    for (idx_t j = 0; j < N; j++) { /* G_A,U' lambda_U from the rows themselves */
        idx_t r = sel[j], f = S->ufirst[r], len = S->ulen[r];
        double lj = lamk[j];
        if (len >= 0) {
            const double *g = Gx + Gp[r];
            for (idx_t c = 0; c < len; c++)
                Gl[f + c] += g[c] * lj;
        } else {
            for (idx_t l = Gp[r]; l < Gp[r + 1]; l++)
                if (Gi[l] < N)
                    Gl[Gi[l]] += Gx[l] * lj;
        }
    }
    if (S->ns) { /* one slack, s = 0: stationarity in s gives its bound's multiplier */
        double soft = 0.0;
        for (idx_t j = 0; j < N; j++)
            soft += lamk[j] * S->soft_f[sel[j]];
        z[N] = 0.0;
        Hu[N] = 0.0;
        lamk[N] = S->rho - soft;
        Gl[N] = -soft - lamk[N];
    }
    rows_u(S, u, v); /* z = [u; 0] */
    for (idx_t i = 0; i < m; i++)
        v[i] = (v[i] - h[i]) / rs[i];
    return 1;
}

/* _certify_rows' wrong-sign test, then check_kkt_rows' residuals and verdict (KKT_EXACT's tolerances): -1 a
 * multiplier below -lam_tol (no report), 0 rejected, 1 accepted; rep: primal, dual, stationarity, complementarity.
 * v: (G z - h) / rs on every row; terms: the rows H_z z, q and G' lambda (3 x nz). */
static int certify(const Step *S, const double *z, const idx_t *idx, const double *lamk, idx_t k, const double *v,
                   const double *terms, double *rep)
{
    const idx_t nz = S->N + S->ns, m = S->problem->m;
    for (idx_t i = 0; i < k; i++)
        if (lamk[i] < -S->lam_tol[idx[i]])
            return -1;
    double sum = 0.0, sl = 0.0;
    for (idx_t c = 0; c < nz; c++)
        sum += z[c];
    for (idx_t i = 0; i < k; i++)
        sl += lamk[i];
    if (!isfinite(sum + sl)) {
        rep[0] = rep[1] = rep[2] = rep[3] = INFINITY;
        return 0;
    }
    double primal = pymax(vmax(v, m), 0.0), dual = 0.0, comp = 0.0;
    if (k) {
        double lmin = vmin(lamk, k), lmax = vmax(lamk, k);
        double lam_scale = pymax(pymax(lmax, -lmin), 1.0);
        dual = pymax(-lmin, 0.0) / lam_scale;
        double cmax = -INFINITY, cmin = INFINITY;
        int nan = 0;
        for (idx_t i = 0; i < k; i++) {
            double c = lamk[i] * v[idx[i]];
            if (c != c)
                nan = 1;
            if (c > cmax)
                cmax = c;
            if (c < cmin)
                cmin = c;
        }
        comp = nan ? NAN : pymax(cmax, -cmin) / lam_scale;
    }
    double amax = 0.0, rmax = -INFINITY, rmin = INFINITY;
    int nan = 0;
    for (idx_t c = 0; c < nz; c++) {
        double t0 = terms[c], t1 = terms[nz + c], t2 = terms[2 * nz + c];
        double a = pymax(pymax(fabs(t0), fabs(t1)), fabs(t2));
        double r = (t0 + t1) + t2;
        if (a != a || r != r)
            nan = 1;
        if (a > amax)
            amax = a;
        if (r > rmax)
            rmax = r;
        if (r < rmin)
            rmin = r;
    }
    double stat = nan ? NAN : pymax(rmax, -rmin) / pymax(amax, 1.0);
    rep[0] = primal;
    rep[1] = dual;
    rep[2] = stat;
    rep[3] = comp;
    return primal <= S->tol[0] && dual <= S->tol[1] && stat <= S->tol[2] && comp <= S->tol[3];
}

/* the dual's stationarity terms for (z, lambda on the rows idx): H_z z = [H u; rho s], q, G' lambda */
static void dual_terms(const Step *S, const double *z, const idx_t *idx, const double *lamk, idx_t k,
                       const double *q, double *terms)
{
    const Problem *P = S->problem;
    const idx_t N = S->N, nz = N + S->ns;
    matvec(S->H, z, terms, N);
    for (idx_t c = N; c < nz; c++)
        terms[c] = S->rho * z[c];
    memcpy(terms + nz, q, (size_t)nz * sizeof(double));
    double *Gl = terms + 2 * nz;
    memset(Gl, 0, (size_t)nz * sizeof(double));
    for (idx_t i = 0; i < k; i++) {
        idx_t r = idx[i];
        for (idx_t l = P->Gp[r]; l < P->Gp[r + 1]; l++)
            Gl[P->Gi[l]] += P->Gx[l] * lamk[i];
    }
}

/* the start working set in the factor's order: the rows whose warm-start source (src) was in prev (have), else the
 * rows [u_unc; 0] violates (gu = G_U u_unc) and the slacks' bounds; returns its size */
static idx_t start_set(const Step *S, const idx_t *prev, idx_t np, const double *gu, const double *h, char *a,
                       idx_t *out)
{
    const idx_t m = S->problem->m;
    idx_t n = 0;
    if (prev != NULL) {
        memset(a, 0, (size_t)m);
        for (idx_t i = 0; i < np; i++)
            a[prev[i]] = 1;
        for (idx_t t = 0; t < m; t++)
            if (a[S->src[S->order[t]]])
                out[n++] = S->order[t];
        return n;
    }
    for (idx_t i = 0; i < m; i++)
        a[i] = gu[i] > h[i];
    for (idx_t i = m - S->ns; i < m; i++)
        a[i] = 1;
    for (idx_t t = 0; t < m; t++)
        if (a[S->order[t]])
            out[n++] = S->order[t];
    return n;
}

static int Step_init(Step *self, PyObject *args, PyObject *kwds)
{
    PyObject *problem, *H, *h0, *Fxa, *order, *src, *slot, *twin, *lam_tol, *soft_f;
    Py_ssize_t ns, kmax;
    double rho, pivot_min, das_tol, tol[4];
    static char *names[] = {"problem", "H", "h0", "Fxa", "order", "src", "slot", "twin", "lam_tol", "soft_f", "ns",
                            "rho", "kmax", "pivot_min", "das_tol", "tol", NULL};
    if (self->ready) {
        PyErr_SetString(PyExc_TypeError, "dual_kernel.Step is already initialised (make a new one)");
        return -1;
    }
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "O!OOOOOOOOOndndd(dddd)", names, &ProblemType, &problem, &H, &h0,
                                     &Fxa, &order, &src, &slot, &twin, &lam_tol, &soft_f, &ns, &rho, &kmax,
                                     &pivot_min, &das_tol, &tol[0], &tol[1], &tol[2], &tol[3]))
        return -1;
    Problem *P = (Problem *)problem;
    if (!P->ready) {
        PyErr_SetString(PyExc_ValueError, "dual_kernel.Step: the Problem is not initialised");
        return -1;
    }
    const idx_t m = P->m, nz = P->nz;
    Buf B[9];
    memset(B, 0, sizeof(B));
    char *mem = NULL;
    int rc = -1;
    if (get(H, &B[0], "H", 0, 0, -1) < 0)
        goto done;
    if (B[0].view.ndim != 2 || B[0].view.shape[0] != B[0].view.shape[1] || B[0].view.shape[0] < 1 || ns < 0 ||
        B[0].view.shape[0] + ns != nz) {
        PyErr_SetString(PyExc_ValueError, "dual_kernel.Step: H must be (N, N) with N >= 1 and N + ns = nz");
        goto done;
    }
    idx_t N = B[0].view.shape[0];
    if (ns > m) { /* the slacks' bounds are the last ns rows (start_set writes a[m - ns .. m - 1]) */
        PyErr_Format(PyExc_ValueError, "dual_kernel.Step: ns = %zd slacks need as many bound rows; the Problem has %zd "
                     "rows", (Py_ssize_t)ns, (Py_ssize_t)m);
        goto done;
    }
    if (get(h0, &B[1], "h0", 0, 0, m) < 0 || get(Fxa, &B[2], "Fxa", 0, 0, -1) < 0)
        goto done;
    if (B[2].view.ndim != 2 || B[2].view.shape[0] != m || B[2].view.shape[1] < 1) {
        PyErr_SetString(PyExc_ValueError, "dual_kernel.Step: Fxa must be (m, na) with na >= 1");
        goto done;
    }
    idx_t na = B[2].view.shape[1];
    if (get(order, &B[3], "order", 0, 1, m) < 0 || get(src, &B[4], "src", 0, 1, m) < 0 ||
        get(slot, &B[5], "slot", 0, 1, m) < 0 || get(lam_tol, &B[6], "lam_tol", 0, 0, m) < 0 ||
        get(soft_f, &B[7], "soft_f", 0, 0, m) < 0 || get(twin, &B[8], "twin", 0, 1, m) < 0)
        goto done;
    if (kmax < 1 || !(rho > 0.0)) {
        PyErr_SetString(PyExc_ValueError, "dual_kernel.Step: kmax must be >= 1 and rho > 0");
        goto done;
    }
    size_t nd = (size_t)N * (size_t)N + (size_t)m * ((size_t)na + 3), ni = 6 * (size_t)m;
    mem = PyMem_Malloc(nd * sizeof(double) + ni * sizeof(idx_t));
    if (mem == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    double *x = (double *)mem;
    idx_t *ix = (idx_t *)(x + nd);
    memcpy(x, B[0].view.buf, (size_t)N * (size_t)N * sizeof(double));
    double *c_h0 = x + (size_t)N * (size_t)N, *c_F = c_h0 + m, *c_lt = c_F + (size_t)m * (size_t)na,
           *c_sf = c_lt + m;
    memcpy(c_h0, B[1].view.buf, (size_t)m * sizeof(double));
    memcpy(c_F, B[2].view.buf, (size_t)m * (size_t)na * sizeof(double));
    memcpy(c_lt, B[6].view.buf, (size_t)m * sizeof(double));
    memcpy(c_sf, B[7].view.buf, (size_t)m * sizeof(double));
    memcpy(ix, B[3].view.buf, (size_t)m * sizeof(idx_t));
    memcpy(ix + m, B[4].view.buf, (size_t)m * sizeof(idx_t));
    memcpy(ix + 2 * m, B[5].view.buf, (size_t)m * sizeof(idx_t));
    memcpy(ix + 3 * m, B[8].view.buf, (size_t)m * sizeof(idx_t));
    idx_t *c_tw = ix + 3 * m, *c_uf = ix + 4 * m, *c_ul = ix + 5 * m;
    int ok = 1;
    for (idx_t i = 0; ok && i < m; i++)
        ok = ix[i] >= 0 && ix[i] < m && ix[m + i] >= 0 && ix[m + i] < m && ix[2 * m + i] >= 0 &&
             ix[2 * m + i] <= N && (ns != 1 || i < m - 1 || ix[2 * m + i] == N) && c_lt[i] > 0.0 &&
             c_tw[i] >= -1 && c_tw[i] < i;
    if (!ok) {
        PyErr_SetString(PyExc_ValueError, "dual_kernel.Step: order and src must hold rows 0..m-1, slot 0..N (N on the "
                        "last row, the slack's bound, with one slack), twin -1 or an earlier row, lam_tol positive "
                        "entries");
        goto done;
    }
    /* each row's entries on U: a run of columns at the start of its CSR row (the box, rate and current rows), else
     * ulen -1 (read entry by entry) */
    for (idx_t i = 0; i < m; i++) {
        idx_t l = P->Gp[i], end = P->Gp[i + 1], cu = 0;
        int run = 1;
        for (idx_t t = l; t < end; t++) {
            if (P->Gi[t] >= N)
                continue;
            if (t != l + cu || (cu && P->Gi[t] != P->Gi[l] + cu))
                run = 0;
            cu++;
        }
        c_uf[i] = cu ? P->Gi[l] : 0;
        c_ul[i] = run ? cu : -1;
    }
    /* a twin's entries on U are exactly this row's negated (so -g of the twin is this row's dot, bit for bit) */
    for (idx_t i = 0; ok && i < m; i++) {
        idx_t t = c_tw[i];
        if (t >= 0 && (c_ul[i] < 0 || c_ul[t] < 0))
            c_tw[i] = t = -1; /* rows read entry by entry: each its own dot */
        if (t < 0)
            continue;
        ok = c_tw[t] < 0 && c_ul[i] == c_ul[t] && c_uf[i] == c_uf[t];
        for (idx_t c = 0; ok && c < c_ul[i]; c++)
            ok = P->Gx[P->Gp[i] + c] == -P->Gx[P->Gp[t] + c];
    }
    if (!ok) {
        PyErr_SetString(PyExc_ValueError, "dual_kernel.Step: a twin row's entries on U are not the row's negated");
        goto done;
    }
    if (self->ready) {
        PyErr_SetString(PyExc_TypeError, "dual_kernel.Step is already initialised (make a new one)");
        goto done;
    }
    Py_INCREF(problem);
    self->problem = P;
    self->mem = mem;
    mem = NULL;
    self->H = x;
    self->h0 = c_h0;
    self->Fxa = c_F;
    self->lam_tol = c_lt;
    self->soft_f = c_sf;
    self->order = ix;
    self->src = ix + m;
    self->slot = ix + 2 * m;
    self->twin = c_tw;
    self->ufirst = c_uf;
    self->ulen = c_ul;
    self->N = N;
    self->ns = ns;
    self->na = na;
    self->kmax = kmax;
    self->rho = rho;
    self->pivot_min = pivot_min;
    self->das_tol = das_tol;
    memcpy(self->tol, tol, sizeof(tol));
    self->ready = 1;
    rc = 0;
done:
    release(B, 9);
    PyMem_Free(mem);
    return rc;
}

enum { NO_STEP = 0, VERTEX = 1, DUAL = 2 };

/* the step's arithmetic (no Python calls; the GIL released): returns NO_STEP, VERTEX or DUAL, or -1 (out of
 * memory, before anything was written) */
typedef struct {
    const double *u_unc, *xa, *start_lam, *prev_lam;
    const idx_t *start, *prev;
    idx_t n0, np;
    int prev_vertex;
    long max_steps;
    idx_t kmax;
    double *z, *lam, *lamk, *rep;
    idx_t *idx;
    idx_t k;
    long steps;
} StepIO;

static int step_run(Step *S, StepIO *io)
{
    const Problem *P = S->problem;
    const idx_t N = S->N, ns = S->ns, nz = N + ns, m = P->m, kv = N + ns;
    /* h, rs, b, v, the start multipliers, the previous ones scattered, G_U u_unc (m each); q, z_unc (nz), terms
     * (3 nz), the vertex's pivots (N); the start set (m), the vertex rows (kv); the membership (m) */
    size_t nd = 7 * (size_t)m + 5 * (size_t)nz + (size_t)N, ni = (size_t)m + (size_t)kv;
    char *mem = PyMem_RawMalloc(nd * sizeof(double) + ni * sizeof(idx_t) + (size_t)m);
    if (mem == NULL)
        return -1;
    double *h = (double *)mem, *rs = h + m, *b = rs + m, *v = b + m, *slam = v + m, *lprev = slam + m;
    double *gu = lprev + m, *q = gu + m, *z_unc = q + nz, *terms = z_unc + nz, *dg = terms + 3 * nz;
    idx_t *sbuf = (idx_t *)(dg + N), *sel = sbuf + m;
    char *a = (char *)(sel + kv);
    int path = NO_STEP, have_gu = 0;
    for (idx_t i = 0; i < m; i++) {
        h[i] = S->h0[i] + dot(S->Fxa + i * S->na, io->xa, S->na);
        rs[i] = 1.0 + fabs(h[i]);
    }
    matvec(S->H, io->u_unc, q, N);
    for (idx_t c = 0; c < N; c++) {
        q[c] = -q[c];
        z_unc[c] = io->u_unc[c];
    }
    for (idx_t c = N; c < nz; c++) {
        q[c] = S->rho;
        z_unc[c] = -1.0; /* the slacks' unconstrained minimiser: rho (s + s^2/2) at s = -1 */
    }
    const idx_t *st = io->start;
    idx_t n0 = io->n0;
    if (st == NULL && (io->prev == NULL || !io->prev_vertex)) {
        if (io->prev == NULL) {
            rows_u(S, io->u_unc, gu);
            have_gu = 1;
        }
        n0 = start_set(S, io->prev, io->np, gu, h, a, sbuf);
        st = sbuf;
    }
    if (io->prev != NULL && ns <= 1) {
        int ok = 1;
        if (st == NULL) { /* the previous vertex shifted by one sample: row j is its row j + 1's predecessor */
            for (idx_t j = 0; j < kv; j++)
                sel[j] = j < N - 1 ? io->prev[j + 1] - 1 : io->prev[j];
            for (idx_t j = 0; ok && j < kv; j++)
                ok = sel[j] >= 0 && sel[j] < m && S->slot[sel[j]] == (j < N ? j : N);
        } else if (n0 == kv) { /* one row per slot */
            for (idx_t j = 0; j < kv; j++)
                sel[j] = -1;
            for (idx_t i = 0; ok && i < n0; i++) { /* a slack's bound row has slot N: none without a slack */
                ok = S->slot[st[i]] < kv;
                if (ok)
                    sel[S->slot[st[i]]] = st[i];
            }
            for (idx_t j = 0; ok && j < kv; j++)
                ok = sel[j] >= 0;
        } else
            ok = 0;
        if (ok && vertex(S, sel, h, rs, q, io->z, io->lamk, v, terms, dg) &&
            certify(S, io->z, sel, io->lamk, kv, v, terms, io->rep) == 1) {
            memcpy(io->idx, sel, (size_t)kv * sizeof(idx_t));
            io->k = kv;
            io->steps = 0;
            path = VERTEX;
            goto out;
        }
    }
    if (st == NULL) { /* (here prev is a vertex: start_set reads no gu) */
        n0 = start_set(S, io->prev, io->np, gu, h, a, sbuf);
        st = sbuf;
    }
    if (!have_gu)
        rows_u(S, io->u_unc, gu);
    for (idx_t i = 0; i < m; i++) /* the dual's linear term b = G z_unc - h, on G's rows */
        b[i] = (gu[i] + row_s(S, i, z_unc)) - h[i];
    const double *start_lam = io->start_lam;
    if (start_lam == NULL && io->prev != NULL) { /* the previous multipliers, shifted as the working set is */
        memset(lprev, 0, (size_t)m * sizeof(double));
        for (idx_t i = 0; i < io->np; i++)
            lprev[io->prev[i]] = io->prev_lam[i];
        for (idx_t i = 0; i < m; i++)
            slam[i] = lprev[S->src[i]];
        start_lam = slam;
    }
    /* the dual's room as DualActiveSet keeps it: grown to the start set's size + 1 (never shrunk), at most
     * max(that size, m) + 1 rows */
    if (n0 >= io->kmax)
        io->kmax = n0 + 1;
    idx_t kmax = io->kmax;
    if (kmax > (n0 > m ? n0 : m) + 1)
        kmax = (n0 > m ? n0 : m) + 1;
    Das s;
    DasWork dw;
    size_t bytes = das_bytes(kmax, n0, m);
    void *dmem = bytes ? PyMem_RawMalloc(bytes) : NULL;
    if (dmem == NULL) {
        PyMem_RawFree(mem);
        return -1;
    }
    das_wire(&s, P, b, rs, kmax, n0, S->pivot_min, &dw, dmem);
    double *dz = terms; /* dz is not needed after the solve: the terms are written later */
    idx_t k = 0;
    long steps = 0;
    int got = das_solve(&s, st, n0, start_lam, io->max_steps, S->das_tol, z_unc, dw.lam, dw.trial, io->lamk,
                        io->idx, dw.r, dw.d, dz, v, io->z, dw.work, &k, &steps);
    PyMem_RawFree(dmem);
    if (got == SETTLED) {
        dual_terms(S, io->z, io->idx, io->lamk, k, q, terms);
        if (certify(S, io->z, io->idx, io->lamk, k, v, terms, io->rep) == 1) {
            io->k = k;
            io->steps = steps;
            path = DUAL;
        }
    }
out:
    if (path != NO_STEP) {
        memset(io->lam, 0, (size_t)m * sizeof(double));
        for (idx_t i = 0; i < io->k; i++)
            io->lam[io->idx[i]] = io->lamk[i];
    }
    PyMem_RawFree(mem);
    return path;
}

/* whether two held buffers share a byte (C-contiguous: each is the byte range [buf, buf + len)) */
static int overlaps(const Buf *a, const Buf *b)
{
    if (!a->held || !b->held || a->view.len <= 0 || b->view.len <= 0)
        return 0;
    uintptr_t a0 = (uintptr_t)a->view.buf, b0 = (uintptr_t)b->view.buf;
    return a0 < b0 + (uintptr_t)b->view.len && b0 < a0 + (uintptr_t)a->view.len;
}

static PyObject *Step_solve(Step *self, PyObject *const *args, Py_ssize_t nargs)
{
    enum { NARGS = 14 };
    if (nargs != NARGS) {
        PyErr_Format(PyExc_TypeError, "Step.solve takes %d arguments (%zd given)", NARGS, nargs);
        return NULL;
    }
    if (!self->ready) {
        PyErr_SetString(PyExc_ValueError, "dual_kernel.Step is not initialised");
        return NULL;
    }
    const idx_t m = self->problem->m, N = self->N, nz = N + self->ns;
    int prev_vertex = PyObject_IsTrue(args[6]);
    if (prev_vertex < 0)
        return NULL;
    long max_steps = PyLong_AsLong(args[7]);
    if (max_steps == -1 && PyErr_Occurred())
        return NULL;
    long tries = PyLong_AsLong(args[8]);
    if (tries == -1 && PyErr_Occurred())
        return NULL;
    Buf B[11];
    memset(B, 0, sizeof(B));
    PyObject *result = NULL;
    /* u_unc, xa, start, start_lam, prev_idx, prev_lam | z, lam, idx, lamk, report */
    if (get(args[0], &B[0], "u_unc", 0, 0, N) < 0 || get(args[1], &B[1], "xa", 0, 0, self->na) < 0 ||
        (args[2] != Py_None && get(args[2], &B[2], "start", 0, 1, -1) < 0) ||
        (args[3] != Py_None && get(args[3], &B[3], "start_lam", 0, 0, m) < 0) ||
        (args[4] != Py_None && get(args[4], &B[4], "prev_idx", 0, 1, -1) < 0))
        goto done;
    StepIO io;
    memset(&io, 0, sizeof(io));
    io.np = args[4] != Py_None ? B[4].view.len / B[4].view.itemsize : 0;
    if ((args[4] == Py_None) != (args[5] == Py_None)) {
        PyErr_SetString(PyExc_TypeError, "dual_kernel: prev_idx and prev_lam are given together or not at all");
        goto done;
    }
    if (args[5] != Py_None && get(args[5], &B[5], "prev_lam", 0, 0, io.np) < 0)
        goto done;
    io.n0 = args[2] != Py_None ? B[2].view.len / B[2].view.itemsize : 0;
    io.start = args[2] != Py_None ? (const idx_t *)B[2].view.buf : NULL;
    io.prev = args[4] != Py_None ? (const idx_t *)B[4].view.buf : NULL;
    for (idx_t i = 0; i < io.n0; i++)
        if (io.start[i] < 0 || io.start[i] >= m) {
            PyErr_Format(PyExc_IndexError, "dual_kernel: start row %zd out of range for %zd rows", io.start[i], m);
            goto done;
        }
    for (idx_t i = 0; i < io.np; i++)
        if (io.prev[i] < 0 || io.prev[i] >= m) {
            PyErr_Format(PyExc_IndexError, "dual_kernel: previous row %zd out of range for %zd rows", io.prev[i], m);
            goto done;
        }
    if (io.prev != NULL && prev_vertex && io.np != N + self->ns) {
        PyErr_Format(PyExc_ValueError, "dual_kernel: a previous vertex has %zd rows, not %zd", io.np, N + self->ns);
        goto done;
    }
    /* the outputs take the largest set either path can return: the dual's at most max(start size, m) + 1 rows (the
     * start set made here has at most m) */
    idx_t n0max = io.start != NULL ? io.n0 : m;
    idx_t cap = (n0max > m ? n0max : m) + 1;
    if (cap < N + self->ns)
        cap = N + self->ns;
    if (get(args[9], &B[6], "z", 1, 0, nz) < 0 || get(args[10], &B[7], "lam", 1, 0, m) < 0 ||
        get(args[11], &B[8], "idx", 1, 1, -1) < 0 || get(args[12], &B[9], "lamk", 1, 0, -1) < 0 ||
        get(args[13], &B[10], "report", 1, 0, 4) < 0)
        goto done;
    if (B[8].view.len / B[8].view.itemsize < cap || B[9].view.len / B[9].view.itemsize < cap) {
        PyErr_Format(PyExc_ValueError, "dual_kernel: idx and lamk need room for %zd rows", cap);
        goto done;
    }
    /* the outputs are written while the inputs are still read (and the outputs in turn): no two may share bytes */
    static const char *names[11] = {"u_unc", "xa", "start", "start_lam", "prev_idx", "prev_lam", "z", "lam", "idx",
                                    "lamk", "report"};
    for (int o = 6; o < 11; o++)
        for (int i = 0; i < o; i++)
            if (overlaps(&B[o], &B[i])) {
                PyErr_Format(PyExc_ValueError, "dual_kernel: the output %s must not overlap %s", names[o], names[i]);
                goto done;
            }
    io.u_unc = (const double *)B[0].view.buf;
    io.xa = (const double *)B[1].view.buf;
    io.start_lam = args[3] != Py_None ? (const double *)B[3].view.buf : NULL;
    io.prev_lam = args[5] != Py_None ? (const double *)B[5].view.buf : NULL;
    io.prev_vertex = prev_vertex;
    io.max_steps = max_steps;
    io.kmax = self->kmax;
    io.z = (double *)B[6].view.buf;
    io.lam = (double *)B[7].view.buf;
    io.idx = (idx_t *)B[8].view.buf;
    io.lamk = (double *)B[9].view.buf;
    io.rep = (double *)B[10].view.buf;
    int path;
    Py_BEGIN_ALLOW_THREADS
    path = step_run(self, &io);
    Py_END_ALLOW_THREADS
    if (io.kmax > self->kmax)
        self->kmax = io.kmax;
    if (path < 0)
        PyErr_NoMemory();
    else if (path == NO_STEP)
        result = Py_NewRef(Py_None);
    else
        result = Py_BuildValue("(inl)", path, io.k, tries + io.steps + 1);
done:
    release(B, 11);
    return result;
}

/* check_kkt_rows' verdict by the kernel (for tests): certify(z, idx, lamk, violation, terms, report) -> -1 (a wrong
 * sign), 0 or 1, the residuals written to report */
static PyObject *Step_certify(Step *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 6) {
        PyErr_Format(PyExc_TypeError, "Step.certify takes 6 arguments (%zd given)", nargs);
        return NULL;
    }
    if (!self->ready) {
        PyErr_SetString(PyExc_ValueError, "dual_kernel.Step is not initialised");
        return NULL;
    }
    const idx_t m = self->problem->m, nz = self->N + self->ns;
    Buf B[6];
    memset(B, 0, sizeof(B));
    PyObject *result = NULL;
    if (get(args[0], &B[0], "z", 0, 0, nz) < 0 || get(args[1], &B[1], "idx", 0, 1, -1) < 0)
        goto done;
    idx_t k = B[1].view.len / B[1].view.itemsize;
    if (get(args[2], &B[2], "lamk", 0, 0, k) < 0 || get(args[3], &B[3], "violation", 0, 0, m) < 0 ||
        get(args[4], &B[4], "terms", 0, 0, 3 * nz) < 0 || get(args[5], &B[5], "report", 1, 0, 4) < 0)
        goto done;
    const idx_t *idx = (const idx_t *)B[1].view.buf;
    for (idx_t i = 0; i < k; i++)
        if (idx[i] < 0 || idx[i] >= m) {
            PyErr_Format(PyExc_IndexError, "dual_kernel: row %zd out of range for %zd rows", idx[i], m);
            goto done;
        }
    int c = certify(self, (const double *)B[0].view.buf, idx, (const double *)B[2].view.buf, k,
                    (const double *)B[3].view.buf, (const double *)B[4].view.buf, (double *)B[5].view.buf);
    result = PyLong_FromLong(c);
done:
    release(B, 6);
    return result;
}

static PyMethodDef Step_methods[] = {
    {"solve", (PyCFunction)(void (*)(void))Step_solve, METH_FASTCALL,
     "solve(u_unc, xa, start, start_lam, prev_idx, prev_lam, prev_vertex, max_steps, tries, z, lam, idx, lamk, "
     "report) -> (path, k, iterations) or None: ConstrainedTrackingQP._exact's step (path 1 the vertex, 2 the dual "
     "active set); the plan z, the multipliers lam (m) and lamk[:k] on the rows idx[:k], the KKT residuals "
     "report; the outputs must not share bytes with the inputs or with each other (ValueError)"},
    {"certify", (PyCFunction)(void (*)(void))Step_certify, METH_FASTCALL,
     "certify(z, idx, lamk, violation, terms, report) -> -1, 0 or 1: the wrong-sign test and check_kkt_rows' "
     "verdict"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject StepType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "motorbench.dual_kernel.Step",
    .tp_doc = "Step(problem, H, h0, Fxa, order, src, slot, twin, lam_tol, soft_f, ns, rho, kmax, pivot_min, das_tol, "
              "tol): "
              "the constrained QP's exact step on a Problem",
    .tp_basicsize = sizeof(Step),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Step_init,
    .tp_dealloc = (destructor)Step_dealloc,
    .tp_methods = Step_methods,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "motorbench.dual_kernel",
    "The compiled dual active-set solve (DualActiveSet.solve's algorithm; motorbench/dual_active_set.py).", -1,
    NULL, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit_dual_kernel(void)
{
    if (PyType_Ready(&ProblemType) < 0 || PyType_Ready(&StepType) < 0)
        return NULL;
    PyObject *mod = PyModule_Create(&module);
    if (mod == NULL)
        return NULL;
    if (PyModule_AddObjectRef(mod, "Problem", (PyObject *)&ProblemType) < 0 ||
        PyModule_AddObjectRef(mod, "Step", (PyObject *)&StepType) < 0 ||
        PyModule_AddIntConstant(mod, "ABI", DUAL_KERNEL_ABI) < 0 ||
        PyModule_AddStringConstant(mod, "SOURCE_SHA256", STR(DUAL_KERNEL_SOURCE_SHA256)) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
