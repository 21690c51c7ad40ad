/* motorbench.box_kernel: the compiled run steps of the box QP's exact active set (motorbench/qp.py).
 *
 * TrackingQP._active_set's start sets and one-run iteration in plain C, with the same tolerances, certificate and
 * decisions as the Python reference (its docstrings and code are the specification), except where a tested
 * quantity is within rounding of its threshold (the two paths round differently; and where products overflow, near
 * 1e306, the kernel skips structural zeros that BLAS multiplies: 0 * inf is NaN there, not here): the previous
 * call's set shifted by one sample, the iteration while its sets are one run {a..b-1} at one bound
 * (TrackingQP._run_steps: tails from R and V = R^-1, heads from C and C^-1, middle runs from the per-start factors
 * inv(chol((H^-1)[a:, a:])), every entry at the bound), the tail bisection (TrackingQP._tail), the run certificate
 * (_run_certificate, _stationary) and the masks' start sets. Where the set leaves the one-run shape the masks hold
 * it and Python's general iteration (TrackingQP._pdas) continues. Only the arithmetic is done differently: the
 * Python path's step is a dozen or more numpy calls on N x N blocks (~1-2 us each at N = 100), here plain loops on
 * the caller's float64 buffers (no numpy headers, no BLAS; triangular blocks skip their zeros and a plan skips the
 * rows of its run, which are the bound), so results differ from the Python path's by rounding.
 *
 * Box(Hc, Hinv, R, V, C0, Ci0, runs, build, up, low, u_min, u_max, tol_x, tol_l, stat2): the fixed data of one
 * TrackingQP, checked once; initialised once. Every matrix (N, N) C-contiguous float64 and read-only: the kernel
 * holds the caller's buffers, not copies (six N x N copies would double the QP's memory), so it refuses writable
 * ones (qp.py passes frozen arrays; whoever holds a writable view of the same memory must not write it). The masks
 * up, low: (N,) writable bool, held (the Python iteration reads and writes the same arrays), with no byte in
 * common. ``runs`` is the dict of middle-run factors by start a (the process cache) and ``build(a)`` makes (and
 * caches) a missing one; a factor is checked ((N - a, N - a) C-contiguous float64) each time it is used and held
 * only during the call.
 *
 * Box.solve(u_unc, out, prev, budget, tail_ratio) -> (code, iterations, run, tail_ratio, budget):
 * - u_unc: (N,) finite float64, any stride (copied);
 * - out: (N,) C-contiguous float64, written; it must not overlap the masks;
 * - prev: the previous call's set: None, a run tuple (a, b, upper) with a, b in 0..N (no run where b <= a once
 *   shifted), or any other object for "the masks hold it";
 * - budget: the active sets the iteration may try (>= 0); tail_ratio: the tail guess's ratio (>= 0, finite).
 * code 0: out is the certified plan after ``iterations`` sets, run = (a, b, upper) its set; 1: the masks hold the
 * set the general iteration continues from after ``iterations`` sets, with ``budget`` (> 0) left; 2: no budget
 * left (nothing settled).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

typedef Py_ssize_t idx_t;

/* The interface version motorbench.qp checks (its KERNEL_ABI): raise both with any change of Box's or solve's
 * arguments, results or meaning, so that a module built from an older source is not used. */
#define BOX_KERNEL_ABI 1
/* the SHA-256 of this file, passed by setup.py (tests/test_kernels.py compares it with the checkout's) */
#ifndef BOX_KERNEL_SOURCE_SHA256
#define BOX_KERNEL_SOURCE_SHA256 unknown
#endif
#define STR_(x) #x
#define STR(x) STR_(x)

enum { SOLVED = 0, GENERAL = 1, NOTHING = 2, FAILED = -1 };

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

/* y = sum_j x[j] A[rows[j], c0:c0+n] (rows of a row-major matrix with row stride ld), in j order per entry: y = A' x
 * over those rows, i.e. A x for a symmetric A */
static void axpy_rows(const double *A, idx_t ld, idx_t r0, idx_t nr, idx_t c0, idx_t n, const double *x, double *y)
{
    for (idx_t i = 0; i < n; i++)
        y[i] = 0.0;
    idx_t j = 0;
    for (; j + 4 <= nr; j += 4) {
        const double *A0 = A + (r0 + j) * ld + c0, *A1 = A0 + ld, *A2 = A1 + ld, *A3 = A2 + ld;
        const double x0 = x[j], x1 = x[j + 1], x2 = x[j + 2], x3 = x[j + 3];
        for (idx_t i = 0; i < n; i++)
            y[i] = (((y[i] + x0 * A0[i]) + x1 * A1[i]) + x2 * A2[i]) + x3 * A3[i];
    }
    for (; j < nr; j++) {
        const double *Aj = A + (r0 + j) * ld + c0;
        const double xj = x[j];
        for (idx_t i = 0; i < n; i++)
            y[i] += xj * Aj[i];
    }
}

/* numpy's argmin/argmax pick the first NaN if there is one: the extreme is then NaN */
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

/* ---------------------------------------------------------------------------------------------------------- */
/* buffers                                                                                                      */

typedef struct {
    Py_buffer view;
    int held;
} Buf;

static void release(Buf *b, int n)
{
    for (int i = 0; i < n; i++)
        if (b[i].held) {
            PyBuffer_Release(&b[i].view);
            b[i].held = 0;
        }
}

/* a C-contiguous buffer of float64 ('d') or bool ('?') with the given shape (n1 < 0: one dimension) */
static int get(PyObject *obj, Buf *buf, const char *name, int writable, int boolean, idx_t n0, idx_t n1)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &buf->view, flags) < 0)
        return -1;
    buf->held = 1;
    const char *f = buf->view.format ? buf->view.format : "B";
    if (*f == '@' || *f == '=')
        f++;
    int ok = boolean ? buf->view.itemsize == 1 && f[0] == '?' && f[1] == '\0'
                     : buf->view.itemsize == (Py_ssize_t)sizeof(double) && f[0] == 'd' && f[1] == '\0';
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "box_kernel: %s must hold %s", name, boolean ? "bool" : "float64");
        return -1;
    }
    int ndim = n1 < 0 ? 1 : 2;
    if (buf->view.ndim != ndim || buf->view.shape[0] != n0 || (ndim == 2 && buf->view.shape[1] != n1)) {
        if (n1 < 0)
            PyErr_Format(PyExc_ValueError, "box_kernel: %s must have shape (%zd,)", name, n0);
        else
            PyErr_Format(PyExc_ValueError, "box_kernel: %s must have shape (%zd, %zd)", name, n0, n1);
        return -1;
    }
    return 0;
}

/* whether two buffers have a byte in common (C-contiguous: [buf, buf + len)) */
static int overlap(const Py_buffer *x, const Py_buffer *y)
{
    const uintptr_t x0 = (uintptr_t)x->buf, y0 = (uintptr_t)y->buf;
    return x->len > 0 && y->len > 0 && x0 < y0 + (uintptr_t)y->len && y0 < x0 + (uintptr_t)x->len;
}

/* ---------------------------------------------------------------------------------------------------------- */
/* the Box object                                                                                               */

enum { HC, HINV, RT, VT, C0, CI0, NMAT };

typedef struct {
    PyObject_HEAD
    Buf data[NMAT + 2]; /* Hc, Hinv, R, V, C0, Ci0; the masks up, low */
    PyObject *runs, *build;
    idx_t N;
    double lo, hi, tol_x, tol_l, stat2;
    double *work; /* u, cand, best, t, r, w: N doubles each, d: 2 N; keep, same: N chars each */
    int ready, busy;
} Box;

typedef struct {
    const double *H, *Hinv, *R, *V, *C0, *Ci0;
    char *up, *low;
    PyObject *runs, *build;
    idx_t N;
    double lo, hi, tol_x, tol_l, stat2;
    double *u, *t, *r, *d, *w;
    char *keep, *same;
} Ctx;

static void set_masks(Ctx *c, idx_t a, idx_t b, int upper)
{
    memset(c->up, 0, (size_t)c->N);
    memset(c->low, 0, (size_t)c->N);
    memset((upper ? c->up : c->low) + a, 1, (size_t)(b - a));
}

/* _start_masks "shifted": entry i now is entry i + 1 of the previous plan (the last entry stays) */
static void shift_masks(Ctx *c)
{
    memmove(c->up, c->up + 1, (size_t)(c->N - 1));
    memmove(c->low, c->low + 1, (size_t)(c->N - 1));
}

/* _start_masks "unconstrained": the bounds the unconstrained plan violates */
static void unconstrained_masks(Ctx *c)
{
    for (idx_t i = 0; i < c->N; i++) {
        c->up[i] = c->u[i] > c->hi;
        c->low[i] = c->u[i] < c->lo;
    }
}

/* _mask_run: the masks' set as one run {a..b-1} at one bound (1), else 0 */
static int mask_run(const Ctx *c, idx_t *a, idx_t *b, int *upper)
{
    idx_t n_up = 0, n_lo = 0;
    for (idx_t i = 0; i < c->N; i++) {
        n_up += c->up[i] != 0;
        n_lo += c->low[i] != 0;
    }
    if ((n_up == 0) == (n_lo == 0))
        return 0;
    const char *mask = n_up ? c->up : c->low;
    idx_t first = 0;
    while (!mask[first])
        first++;
    idx_t last = first + (n_up ? n_up : n_lo);
    for (idx_t i = first; i < last; i++)
        if (!mask[i])
            return 0;
    *a = first;
    *b = last;
    *upper = n_up > 0;
    return 1;
}

/* _run_certificate on r = H (u_unc - U): -1 if the multipliers r[a:b] have the wrong sign by more than tol_l (r
 * untouched), else whether r vanishes off the run (r[a:b] zeroed) */
static int run_certificate(const Ctx *c, double *r, idx_t a, idx_t b, int upper)
{
    const double *lam = r + a;
    idx_t n = b - a;
    if (upper ? vmin(lam, n) < -c->tol_l : vmax(lam, n) > c->tol_l)
        return -1;
    double lam2 = dot(lam, lam, n);
    memset(r + a, 0, (size_t)n * sizeof(double));
    double r2 = dot(r, r, c->N);
    /* _stationary: Python's max(lam2 / n, 1.0) keeps a NaN first argument */
    double s = n ? lam2 / (double)n : 0.0;
    if (1.0 > s)
        s = 1.0;
    return r2 <= c->stat2 * s;
}

/* r = H (u - U) */
static void measure(Ctx *c, const double *U)
{
    for (idx_t i = 0; i < c->N; i++)
        c->t[i] = c->u[i] - U[i];
    axpy_rows(c->H, c->N, 0, c->N, 0, c->N, c->t, c->r);
}

/* the tail {a..N-1} at the bound: U = u - R[:, a:] (V[a:, a:] (u[a:] - bound)), U[a:] = bound */
static void tail_plan(Ctx *c, idx_t a, double bound, double *U)
{
    const idx_t N = c->N, n = N - a;
    double *d = c->d, *w = c->w;
    for (idx_t j = 0; j < n; j++)
        d[j] = c->u[a + j] - bound;
    for (idx_t i = 0; i < n; i++) /* V upper: row a + i from column a + i */
        w[i] = dot(c->V + (a + i) * N + a + i, d + i, n - i);
    for (idx_t i = 0; i < a; i++) /* R upper: row i < a from column a (the rows of the run are the bound) */
        U[i] = c->u[i] - dot(c->R + i * N + a, w, n);
    for (idx_t i = a; i < N; i++)
        U[i] = bound;
}

/* the head {0..b-1} at the bound: U = u - C0[:, :b] (Ci0[:b, :b] (u[:b] - bound)), U[:b] = bound */
static void head_plan(Ctx *c, idx_t b, double bound, double *U)
{
    const idx_t N = c->N;
    double *d = c->d, *w = c->w;
    for (idx_t j = 0; j < b; j++)
        d[j] = c->u[j] - bound;
    for (idx_t i = 0; i < b; i++) /* Ci0 lower: row i to column i */
        w[i] = dot(c->Ci0 + i * N, d, i + 1);
    for (idx_t i = 0; i < b; i++)
        U[i] = bound;
    for (idx_t i = b; i < N; i++) /* C0 lower: row i >= b to column b - 1 (the rows of the run are the bound) */
        U[i] = c->u[i] - dot(c->C0 + i * N, w, b);
}

/* the middle run {a..b-1} from Ci = inv(chol((H^-1)[a:, a:])) (lower, (N - a) x (N - a)): lam = Ci' (Ci d) into
 * lam (n), U = u - (H^-1)[:, a:b] lam, U[a:b] = bound */
static void middle_plan(Ctx *c, const double *Ci, idx_t a, idx_t b, double bound, double *U, double *lam)
{
    const idx_t N = c->N, n = b - a, ld = N - a;
    double *d = c->d, *w = c->w;
    for (idx_t j = 0; j < n; j++)
        d[j] = c->u[a + j] - bound;
    for (idx_t i = 0; i < n; i++)
        w[i] = dot(Ci + i * ld, d, i + 1);
    for (idx_t j = 0; j < n; j++)
        lam[j] = 0.0;
    for (idx_t i = 0; i < n; i++) { /* lam = Ci[:n, :n]' w: row i of Ci adds to lam[:i+1] */
        const double *row = Ci + i * ld;
        const double wi = w[i];
        for (idx_t j = 0; j <= i; j++)
            lam[j] += wi * row[j];
    }
    /* (H^-1)[:, a:b] lam = sum_j lam_j (H^-1)[a + j, :], off the run (its entries are the bound) */
    axpy_rows(c->Hinv, N, a, n, 0, a, lam, U);
    axpy_rows(c->Hinv, N, a, n, b, N - b, lam, U + b);
    for (idx_t i = 0; i < a; i++)
        U[i] = c->u[i] - U[i];
    for (idx_t i = a; i < b; i++)
        U[i] = bound;
    for (idx_t i = b; i < N; i++)
        U[i] = c->u[i] - U[i];
}

/* the middle-run factor of start a: runs[a], else build(a) (which caches it); held in fb until released */
static int middle_factor(Ctx *c, idx_t a, Buf *fb)
{
    PyObject *key = PyLong_FromSsize_t(a);
    if (key == NULL)
        return -1;
    PyObject *f = PyDict_GetItemWithError(c->runs, key);
    if (f != NULL)
        Py_INCREF(f);
    else if (!PyErr_Occurred())
        f = PyObject_CallOneArg(c->build, key);
    Py_DECREF(key);
    if (f == NULL)
        return -1;
    int rc = get(f, fb, "a middle-run factor", 0, 0, c->N - a, c->N - a);
    Py_DECREF(f); /* the buffer holds its own reference */
    return rc;
}

/* TrackingQP._run_steps from the run {a..b-1}: SOLVED (the plan in U, its set in *ra, *rb), GENERAL (the masks hold
 * the next set), FAILED (a Python error); *used: the active sets tried */
static int run_steps(Ctx *c, idx_t a, idx_t b, int upper, long budget, double *U, long *used, idx_t *ra, idx_t *rb)
{
    const idx_t N = c->N;
    const double lo = c->lo, hi = c->hi, tol_x = c->tol_x, tol_l = c->tol_l;
    double *lam_solved = c->d + N; /* d's second half (d has 2 N doubles) */
    for (long k = 1; k <= budget; k++) {
        const idx_t n = b - a;
        const double bound = upper ? hi : lo;
        int measured = 1;
        double u_hi, u_lo;
        if (n == N) {
            for (idx_t i = 0; i < N; i++)
                U[i] = bound;
            u_hi = u_lo = bound;
        } else {
            if (b == N)
                tail_plan(c, a, bound, U);
            else if (a == 0)
                head_plan(c, b, bound, U);
            else {
                Buf fb = {0};
                if (middle_factor(c, a, &fb) < 0) {
                    release(&fb, 1);
                    return FAILED;
                }
                middle_plan(c, (const double *)fb.view.buf, a, b, bound, U, lam_solved);
                release(&fb, 1);
                measured = 0;
            }
            u_hi = vmax(U, N);
            u_lo = vmin(U, N);
        }
        const int feasible = u_hi <= hi + tol_x && u_lo >= lo - tol_x;
        const double *lam = lam_solved;
        if (measured) {
            measure(c, U);
            lam = c->r + a;
        }
        if (feasible && (measured || (upper ? vmin(lam, n) >= -tol_l : vmax(lam, n) <= tol_l))) {
            if (!measured)
                measure(c, U); /* the measured multipliers on the run */
            int certified = run_certificate(c, c->r, a, b, upper);
            if (certified >= 0) { /* the measured multipliers' signs are right */
                *used = k;
                if (!certified) {
                    set_masks(c, a, b, upper);
                    return GENERAL;
                }
                if (u_hi > hi) /* a free entry within tol_x above the box: clipped (as np.clip would) */
                    for (idx_t i = 0; i < N; i++)
                        U[i] = U[i] < hi ? U[i] : hi;
                if (u_lo < lo)
                    for (idx_t i = 0; i < N; i++)
                        U[i] = U[i] > lo ? U[i] : lo;
                *ra = a;
                *rb = b;
                return SOLVED;
            }
            /* The measured signs disagree with the solve's: the general iteration tries the set. Deliberately
             * untested: the solve's multipliers and the measured ones H (u_unc - U) on the run are the same numbers
             * in exact arithmetic, so this needs a multiplier within rounding (~1e-16 of |H| |u|) of -tol_l, where
             * each path rounds its own way; no shipped sequence reaches it, and a forced case would test rounding,
             * not the decision (which is the Python path's, line for line). */
            if (!measured) {
                *used = k;
                set_masks(c, a, b, upper);
                return GENERAL;
            }
        }
        /* the iteration's update from this iterate (the run's entries are exactly at the bound: not "free") */
        char *keep = c->keep, *same = c->same;
        for (idx_t i = 0; i < n; i++)
            keep[i] = upper ? lam[i] >= -tol_l : lam[i] <= tol_l;
        if (upper ? u_lo < lo - tol_x : u_hi > hi + tol_x) { /* the other bound joins: not one run */
            for (idx_t i = 0; i < N; i++) {
                c->up[i] = U[i] > hi + tol_x;
                c->low[i] = U[i] < lo - tol_x;
            }
            memcpy((upper ? c->up : c->low) + a, keep, (size_t)n);
            *used = k;
            return GENERAL;
        }
        for (idx_t i = 0; i < N; i++)
            same[i] = upper ? U[i] > hi + tol_x : U[i] < lo - tol_x;
        memcpy(same + a, keep, (size_t)n);
        idx_t first = -1, last = -1, count = 0;
        for (idx_t i = 0; i < N; i++)
            if (same[i]) {
                if (first < 0)
                    first = i;
                last = i;
                count++;
            }
        if (count == 0 || last - first + 1 != count) {
            memcpy(upper ? c->up : c->low, same, (size_t)N);
            memset(upper ? c->low : c->up, 0, (size_t)N);
            *used = k;
            return GENERAL;
        }
        a = first;
        b = last + 1;
    }
    set_masks(c, a, b, upper);
    *used = budget;
    return GENERAL;
}

/* TrackingQP._tail at the bound (upper or lower): SOLVED (the plan in U, its run {*m..N-1}) or GENERAL (not
 * certified; the masks untouched); *tries: the candidate sets evaluated (and the certificate) */
static int tail(Ctx *c, int upper, double *ratio, double *U, double *cand, double *best, long *tries, idx_t *m_out)
{
    const idx_t N = c->N;
    const double lo = c->lo, hi = c->hi, tol_x = c->tol_x, bound = upper ? hi : lo;
    idx_t n_viol = 0;
    for (idx_t i = 0; i < N; i++)
        n_viol += upper ? c->u[i] > hi : c->u[i] < lo;
    /* guess = min(N - 1, max(1, N - round(ratio n_viol))), Python's round: half to even, as rint by default */
    double g = (double)N - rint(*ratio * (double)n_viol);
    if (!(g >= 1.0))
        g = 1.0;
    if (g > (double)(N - 1))
        g = (double)(N - 1);
    idx_t a = 0, z = N, m = (idx_t)g, step = 1;
    int direction = 0, have_best = 0;
    long n_tries = 0;
    while (z - a > 1) {
        n_tries++;
        tail_plan(c, m, bound, cand);
        if (upper ? vmax(cand, m) <= hi + tol_x : vmin(cand, m) >= lo - tol_x) {
            a = m;
            double *tmp = best;
            best = cand;
            cand = tmp;
            have_best = 1;
            if (direction >= 0) { /* galloping up */
                direction = 1;
                m = m + step < z - 1 ? m + step : z - 1;
                step *= 2;
                if (m > a)
                    continue;
            }
        } else {
            z = m;
            if (direction <= 0) { /* galloping down */
                direction = -1;
                m = m - step > a + 1 ? m - step : a + 1;
                step *= 2;
                if (m < z)
                    continue;
            }
        }
        direction = 2; /* bracketed: bisect */
        m = (a + z) / 2;
    }
    m = a;
    *m_out = m;
    if (n_viol > 0 && m < N)
        *ratio = (double)(N - m) / (double)n_viol;
    if (have_best)
        memcpy(U, best, (size_t)N * sizeof(double));
    else
        for (idx_t i = 0; i < N; i++)
            U[i] = bound;
    if (m > 0 && (upper ? vmin(U, m) < lo - tol_x : vmax(U, m) > hi + tol_x)) {
        *tries = n_tries;
        return GENERAL;
    }
    *tries = n_tries + 1;
    measure(c, U);
    if (run_certificate(c, c->r, m, N, upper) != 1)
        return GENERAL;
    for (idx_t i = 0; i < m; i++)
        U[i] = U[i] < lo ? lo : (U[i] > hi ? hi : U[i]);
    return SOLVED;
}

static void Box_dealloc(Box *self)
{
    release(self->data, NMAT + 2);
    Py_XDECREF(self->runs);
    Py_XDECREF(self->build);
    PyMem_Free(self->work);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Box_init(Box *self, PyObject *args, PyObject *kwds)
{
    static char *names[] = {"Hc", "Hinv", "R", "V", "C0", "Ci0", "runs", "build", "up", "low", "u_min", "u_max",
                            "tol_x", "tol_l", "stat2", NULL};
    static const char *mat_names[] = {"Hc", "Hinv", "R", "V", "C0", "Ci0"};
    if (self->ready) {
        PyErr_SetString(PyExc_TypeError, "box_kernel.Box is already initialised (make a new one)");
        return -1;
    }
    PyObject *M[NMAT], *runs, *build, *up, *low;
    double lo, hi, tol_x, tol_l, stat2;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "OOOOOOO!OOOddddd", names, &M[0], &M[1], &M[2], &M[3], &M[4], &M[5],
                                     &PyDict_Type, &runs, &build, &up, &low, &lo, &hi, &tol_x, &tol_l, &stat2))
        return -1;
    if (!PyCallable_Check(build)) {
        PyErr_SetString(PyExc_TypeError, "box_kernel.Box: build must be callable");
        return -1;
    }
    if (!(isfinite(lo) && isfinite(hi) && lo < hi && isfinite(tol_x) && tol_x >= 0.0 && isfinite(tol_l) &&
          tol_l >= 0.0 && isfinite(stat2) && stat2 >= 0.0)) {
        PyErr_SetString(PyExc_ValueError, "box_kernel.Box: the bounds must be finite with u_min < u_max and the "
                                          "tolerances finite and >= 0");
        return -1;
    }
    Buf B[NMAT + 2];
    memset(B, 0, sizeof(B));
    double *work = NULL;
    int rc = -1;
    /* N from Hc's shape, then every buffer checked against it */
    if (PyObject_GetBuffer(M[0], &B[0].view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0)
        goto done;
    B[0].held = 1;
    if (B[0].view.ndim != 2 || B[0].view.shape[0] != B[0].view.shape[1] || B[0].view.shape[0] < 1) {
        PyErr_SetString(PyExc_ValueError, "box_kernel.Box: Hc must be (N, N) with N >= 1");
        goto done;
    }
    const idx_t N = B[0].view.shape[0];
    release(B, 1);
    for (int i = 0; i < NMAT; i++) {
        if (get(M[i], &B[i], mat_names[i], 0, 0, N, N) < 0)
            goto done;
        if (!B[i].view.readonly) { /* held, not copied: a writable one could change under the kernel */
            PyErr_Format(PyExc_ValueError, "box_kernel.Box: %s must be read-only (the kernel holds it, not a copy)",
                         mat_names[i]);
            goto done;
        }
    }
    if (get(up, &B[NMAT], "up", 1, 1, N, -1) < 0 || get(low, &B[NMAT + 1], "low", 1, 1, N, -1) < 0)
        goto done;
    for (int i = 0; i < NMAT + 1; i++)
        if (overlap(&B[i].view, &B[NMAT + 1].view) || (i < NMAT && overlap(&B[i].view, &B[NMAT].view))) {
            PyErr_SetString(PyExc_ValueError, "box_kernel.Box: up and low must be two arrays with no byte in common "
                                              "with each other or the matrices");
            goto done;
        }
    /* u, cand, best, t, r, w: N doubles each; d: 2 N (the run's differences, then a middle run's multipliers);
     * keep, same: N chars each: 66 N bytes, which cannot overflow (N x N doubles already exist) */
    work = PyMem_Malloc((size_t)N * (8 * sizeof(double) + 2));
    if (work == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    if (self->ready) {
        PyErr_SetString(PyExc_TypeError, "box_kernel.Box is already initialised (make a new one)");
        goto done;
    }
    memcpy(self->data, B, sizeof(B));
    memset(B, 0, sizeof(B));
    Py_INCREF(runs);
    Py_INCREF(build);
    self->runs = runs;
    self->build = build;
    self->work = work;
    work = NULL;
    self->N = N;
    self->lo = lo;
    self->hi = hi;
    self->tol_x = tol_x;
    self->tol_l = tol_l;
    self->stat2 = stat2;
    self->ready = 1;
    rc = 0;
done:
    release(B, NMAT + 2);
    PyMem_Free(work);
    return rc;
}

/* TrackingQP._active_set up to the general iteration */
static int active_set(Ctx *c, PyObject *prev, long budget, double *ratio, double *U, double *cand, double *best,
                      long *iterations, idx_t *ra, idx_t *rb, int *rupper, long *left)
{
    const idx_t N = c->N;
    long tries = 0;
    int run = 0, masks = 0, upper = 0;
    idx_t a = 0, b = 0;
    if (PyTuple_Check(prev)) { /* (a, b, upper), the common case: shifted by one sample, a tail stays a tail */
        if (PyTuple_GET_SIZE(prev) != 3) {
            PyErr_SetString(PyExc_ValueError, "box_kernel: prev must be (a, b, upper)");
            return FAILED;
        }
        a = PyLong_AsSsize_t(PyTuple_GET_ITEM(prev, 0));
        if (a == -1 && PyErr_Occurred())
            return FAILED;
        b = PyLong_AsSsize_t(PyTuple_GET_ITEM(prev, 1));
        if (b == -1 && PyErr_Occurred())
            return FAILED;
        upper = PyObject_IsTrue(PyTuple_GET_ITEM(prev, 2));
        if (upper < 0)
            return FAILED;
        if (!(0 <= a && a <= N && 0 <= b && b <= N)) {
            PyErr_Format(PyExc_ValueError, "box_kernel: prev run (%zd, %zd) is not within 0..%zd", a, b, N);
            return FAILED;
        }
        a = a ? a - 1 : 0;
        b = b == N ? b : b - 1;
        run = b > a;
    } else if (prev != Py_None) { /* "masks" */
        shift_masks(c);
        run = mask_run(c, &a, &b, &upper);
        masks = !run;
    }
    if (run) {
        long used;
        int got = run_steps(c, a, b, upper, budget, U, &used, ra, rb);
        if (got == FAILED)
            return FAILED;
        tries = used;
        if (got == SOLVED) {
            *iterations = tries;
            *rupper = upper;
            return SOLVED;
        }
        budget -= tries;
        run = 0;
        masks = 1;
    }
    const double last = c->u[N - 1];
    if (last > c->hi || last < c->lo) {
        upper = last > c->hi;
        long tried;
        idx_t m;
        if (tail(c, upper, ratio, U, cand, best, &tried, &m) == SOLVED) {
            *iterations = tried; /* as the Python path: the tail's own candidates and certificate */
            *ra = m;
            *rb = N;
            *rupper = upper;
            return SOLVED;
        }
        tries += tried;
        run = 1;
        masks = 0;
        a = m;
        b = N;
    }
    if (!masks && !run) {
        unconstrained_masks(c);
        run = mask_run(c, &a, &b, &upper);
    }
    if (run && budget > 0) {
        long used;
        int got = run_steps(c, a, b, upper, budget, U, &used, ra, rb);
        if (got == FAILED)
            return FAILED;
        if (got == SOLVED) {
            *iterations = tries + used;
            *rupper = upper;
            return SOLVED;
        }
        tries += used;
        budget -= used;
    }
    *iterations = tries;
    *left = budget;
    return budget > 0 ? GENERAL : NOTHING;
}

static PyObject *Box_solve(Box *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 5) {
        PyErr_Format(PyExc_TypeError, "Box.solve takes 5 arguments (%zd given)", nargs);
        return NULL;
    }
    if (!self->ready) {
        PyErr_SetString(PyExc_ValueError, "box_kernel.Box is not initialised");
        return NULL;
    }
    if (self->busy) { /* a middle-run factor's build ran Python code that called solve again */
        PyErr_SetString(PyExc_RuntimeError, "box_kernel.Box.solve is already running on this object");
        return NULL;
    }
    const idx_t N = self->N;
    long budget = PyLong_AsLong(args[3]);
    if (budget == -1 && PyErr_Occurred())
        return NULL;
    if (budget < 0) {
        PyErr_SetString(PyExc_ValueError, "box_kernel: budget must be >= 0");
        return NULL;
    }
    double ratio = PyFloat_AsDouble(args[4]);
    if (ratio == -1.0 && PyErr_Occurred())
        return NULL;
    if (!(isfinite(ratio) && ratio >= 0.0)) {
        PyErr_SetString(PyExc_ValueError, "box_kernel: tail_ratio must be finite and >= 0");
        return NULL;
    }
    Buf B[2];
    memset(B, 0, sizeof(B));
    PyObject *result = NULL;
    /* u_unc: any stride, copied */
    if (PyObject_GetBuffer(args[0], &B[0].view, PyBUF_RECORDS_RO) < 0)
        return NULL;
    B[0].held = 1;
    const char *f = B[0].view.format ? B[0].view.format : "B";
    if (*f == '@' || *f == '=')
        f++;
    if (B[0].view.itemsize != (Py_ssize_t)sizeof(double) || f[0] != 'd' || f[1] != '\0' || B[0].view.ndim != 1 ||
        B[0].view.shape[0] != N) {
        PyErr_Format(PyExc_ValueError, "box_kernel: u_unc must be float64 of shape (%zd,)", N);
        goto done;
    }
    if (get(args[1], &B[1], "out", 1, 0, N, -1) < 0)
        goto done;
    for (int i = 0; i < NMAT + 2; i++)
        if (overlap(&B[1].view, &self->data[i].view)) {
            PyErr_SetString(PyExc_ValueError, "box_kernel: out must have no byte in common with the masks or the "
                                              "matrices");
            goto done;
        }
    double *w = self->work;
    Ctx c;
    c.H = (const double *)self->data[HC].view.buf;
    c.Hinv = (const double *)self->data[HINV].view.buf;
    c.R = (const double *)self->data[RT].view.buf;
    c.V = (const double *)self->data[VT].view.buf;
    c.C0 = (const double *)self->data[C0].view.buf;
    c.Ci0 = (const double *)self->data[CI0].view.buf;
    c.up = (char *)self->data[NMAT].view.buf;
    c.low = (char *)self->data[NMAT + 1].view.buf;
    c.runs = self->runs;
    c.build = self->build;
    c.N = N;
    c.lo = self->lo;
    c.hi = self->hi;
    c.tol_x = self->tol_x;
    c.tol_l = self->tol_l;
    c.stat2 = self->stat2;
    c.u = w;
    double *cand = w + N, *best = w + 2 * N;
    c.t = w + 3 * N;
    c.r = w + 4 * N;
    c.w = w + 5 * N;
    c.d = w + 6 * N; /* 2 N */
    c.keep = (char *)(w + 8 * N);
    c.same = c.keep + N;
    const char *src = (const char *)B[0].view.buf;
    const Py_ssize_t stride = B[0].view.strides ? B[0].view.strides[0] : (Py_ssize_t)sizeof(double);
    for (idx_t i = 0; i < N; i++) {
        double v;
        memcpy(&v, src + i * stride, sizeof(double));
        if (!isfinite(v)) {
            PyErr_SetString(PyExc_ValueError, "box_kernel: u_unc must be finite");
            goto done;
        }
        c.u[i] = v;
    }
    long iterations = 0, left = 0;
    idx_t ra = 0, rb = 0;
    int rupper = 0;
    self->busy = 1;
    int got = active_set(&c, args[2], budget, &ratio, (double *)B[1].view.buf, cand, best, &iterations, &ra, &rb,
                         &rupper, &left);
    self->busy = 0;
    if (got == FAILED)
        goto done;
    if (got == SOLVED)
        result = Py_BuildValue("(il(nnO)dl)", got, iterations, ra, rb, rupper ? Py_True : Py_False, ratio, 0L);
    else
        result = Py_BuildValue("(ilOdl)", got, iterations, Py_None, ratio, left);
done:
    release(B, 2);
    return result;
}

static PyMethodDef Box_methods[] = {
    {"solve", (PyCFunction)(void (*)(void))Box_solve, METH_FASTCALL,
     "solve(u_unc, out, prev, budget, tail_ratio) -> (code, iterations, run, tail_ratio, budget): TrackingQP's "
     "active set up to its general iteration (motorbench/qp.py); code 0: out is the certified plan and run = "
     "(a, b, upper) its set, 1: the masks hold the set the general iteration continues from, 2: no budget left"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject BoxType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "motorbench.box_kernel.Box",
    .tp_doc = "Box(Hc, Hinv, R, V, C0, Ci0, runs, build, up, low, u_min, u_max, tol_x, tol_l, stat2): a "
              "TrackingQP's fixed data for its active set's run steps",
    .tp_basicsize = sizeof(Box),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Box_init,
    .tp_dealloc = (destructor)Box_dealloc,
    .tp_methods = Box_methods,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "motorbench.box_kernel",
    "The compiled run steps of the box QP's exact active set (TrackingQP's; motorbench/qp.py).", -1,
    NULL, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit_box_kernel(void)
{
    if (PyType_Ready(&BoxType) < 0)
        return NULL;
    PyObject *mod = PyModule_Create(&module);
    if (mod == NULL)
        return NULL;
    if (PyModule_AddObjectRef(mod, "Box", (PyObject *)&BoxType) < 0 ||
        PyModule_AddIntConstant(mod, "ABI", BOX_KERNEL_ABI) < 0 ||
        PyModule_AddStringConstant(mod, "SOURCE_SHA256", STR(BOX_KERNEL_SOURCE_SHA256)) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
