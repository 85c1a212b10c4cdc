/* The exact prioritized step of solver/active_set.py in C (cs_exact_step, see kernel.h).
 *
 * The same algorithm, branch for branch: per level the damped model from a singular value
 * decomposition (one-sided Jacobi here, LAPACK's divide and conquer there: the same values to
 * round-off, so the same rank), the primal-dual predictor, the dual method of Goldfarb and
 * Idnani, the primal active set, the cut back; then the level's task value pinned.  The pins
 * are kept as orthonormal rows Q (P = I - Q^T Q, as numpy's P = I - sum V_r^T V_r), so a
 * projection costs 2 r |Q| instead of r^2.  A working set's Gram system keeps its Cholesky
 * factor across the set's changes (a row joining appended, a row leaving deleted by Givens
 * rotations) where numpy solves each afresh: the same step to round-off, not to the bit.
 * Thresholds are those of active_set.py. */
#include <float.h>
#include <math.h>
#include <setjmp.h>
#include <stdlib.h>
#include <string.h>

#include "kernel.h"

#define FLOOR 1e-3
#define RECOVER 1e-9
#define BLOCK 1e-9
#define DEPENDENT 1e-9
#define SHORT 1e-9
#define RELAX 1e-10
#define PREDICT_CAP 12
#define ROUND 1e-10
#define CROSSED 1e-8
#define ADDS 4
#define ILL 1e-6
#define DIVERGE 10.0

/* ---- scratch memory: a stack of chunks, released to a mark ---- */

typedef struct Chunk {
    struct Chunk *prev;
    size_t size, used;
    int owned; /* malloc'ed here (else the caller's workspace) */
    double *data;
} Chunk;

typedef struct {
    Chunk *top;
    jmp_buf fail;
} Arena;

typedef struct {
    Chunk *top;
    size_t used;
} Mark;

static double *take(Arena *a, size_t n) {
    if (n == 0) n = 1;
    if (!a->top || a->top->used + n > a->top->size) {
        size_t size = n > ((size_t)1 << 16) ? n : ((size_t)1 << 16);
        Chunk *c = malloc(sizeof(Chunk) + size * sizeof(double));
        if (!c) longjmp(a->fail, 1);
        c->data = (double *)(c + 1);
        c->owned = 1;
        c->prev = a->top;
        c->size = size;
        c->used = 0;
        a->top = c;
    }
    double *p = a->top->data + a->top->used;
    a->top->used += n;
    return p;
}

static int *take_ints(Arena *a, size_t n) { return (int *)take(a, (n + 1) / 2); }

static Mark mark(const Arena *a) {
    Mark m = {a->top, a->top ? a->top->used : 0};
    return m;
}

static void release(Arena *a, Mark m) {
    while (a->top != m.top) {
        Chunk *prev = a->top->prev;
        if (a->top->owned) free(a->top);
        a->top = prev;
    }
    if (a->top) a->top->used = m.used;
}

/* ---- small dense linear algebra ---- */

/* s[k] += x[k] y[k] for k < 4: one step of four partial sums. */
static inline void madd4(double *s, const double *x, const double *y) {
    s[0] += x[0] * y[0];
    s[1] += x[1] * y[1];
    s[2] += x[2] * y[2];
    s[3] += x[3] * y[3];
}

/* The four partial sums of madd4, a tail of n mod 4 terms added to the first, then summed in
 * pairs. */
static double finish4(double *s, const double *a, const double *b, int i, int n) {
    for (; i < n; ++i) s[0] += a[i] * b[i];
    return (s[0] + s[2]) + (s[1] + s[3]);
}

/* (Four partial sums, as a vectorised BLAS sums: the latency of one chain of additions
 * would bound every product.) */
static double dot(const double *a, const double *b, int n) {
    double s[4] = {0.0, 0.0, 0.0, 0.0};
    int i = 0;
    for (; i + 4 <= n; i += 4) madd4(s, a + i, b + i);
    return finish4(s, a, b, i, n);
}

/* dot(a, b_q, n) of one vector against four at once, each sum made as dot makes it (the same
 * numbers): a is read once for the four (a Gram matrix's rows are dot after dot). */
static void dot4(const double *a, const double *b0, const double *b1, const double *b2,
                 const double *b3, int n, double *out) {
    double p[4] = {0.0, 0.0, 0.0, 0.0}, q[4] = {0.0, 0.0, 0.0, 0.0};
    double u[4] = {0.0, 0.0, 0.0, 0.0}, v[4] = {0.0, 0.0, 0.0, 0.0};
    int i = 0;
    for (; i + 4 <= n; i += 4) {
        madd4(p, a + i, b0 + i);
        madd4(q, a + i, b1 + i);
        madd4(u, a + i, b2 + i);
        madd4(v, a + i, b3 + i);
    }
    out[0] = finish4(p, a, b0, i, n);
    out[1] = finish4(q, a, b1, i, n);
    out[2] = finish4(u, a, b2, i, n);
    out[3] = finish4(v, a, b3, i, n);
}

/* y += t x */
static void axpy(double t, const double *x, double *y, int n) {
    for (int i = 0; i < n; ++i) y[i] += t * x[i];
}

/* Row q of B: at B + idx[q] * r, or B + q * r without idx. */
static const double *row_of(const double *B, const int *idx, int q, int r) {
    return B + (size_t)(idx ? idx[q] : q) * r;
}

/* out[q] = dot(a, row q of B) for n rows (row_of), four at a time (dot4: the same numbers). */
static void dots(const double *a, const double *B, const int *idx, int n, int r, double *out) {
    int q = 0;
    for (; q + 4 <= n; q += 4)
        dot4(a, row_of(B, idx, q, r), row_of(B, idx, q + 1, r), row_of(B, idx, q + 2, r),
             row_of(B, idx, q + 3, r), r, out + q);
    for (; q < n; ++q) out[q] = dot(a, row_of(B, idx, q, r), r);
}

/* axpy(-c[q], row q of B, y) for q = 0 .. n-1 in order (row_of), four rows a pass over y:
 * each element gets the same additions in the same order, the same numbers. */
static void minus_rows(const double *c, const double *B, const int *idx, int n, int r,
                       double *y) {
    int q = 0;
    for (; q + 4 <= n; q += 4) {
        const double *x0 = row_of(B, idx, q, r), *x1 = row_of(B, idx, q + 1, r);
        const double *x2 = row_of(B, idx, q + 2, r), *x3 = row_of(B, idx, q + 3, r);
        double t0 = -c[q], t1 = -c[q + 1], t2 = -c[q + 2], t3 = -c[q + 3];
        for (int i = 0; i < r; ++i) {
            double v = y[i];
            v += t0 * x0[i];
            v += t1 * x1[i];
            v += t2 * x2[i];
            v += t3 * x3[i];
            y[i] = v;
        }
    }
    for (; q < n; ++q) axpy(-c[q], row_of(B, idx, q, r), y, r);
}

/* A row-major matrix by its nonzero entries (the hard rows in reduced coordinates and the
 * equalities' basis are mostly zeros: a box row is one dof's row of the basis). */
typedef struct {
    int rows, cols;
    int *start, *col; /* start[rows + 1] */
    double *val;
    int mirror; /* the last `mirror` rows are the negated `mirror` rows before them (0: none) */
} Sparse;

/* known >= 0: the same matrix as the last call's, its `known` nonzeros already in place (the
 * arena hands out the same memory of the caller's workspace in the same order). */
static void sparse_of(Arena *ar, const double *M, int rows, int cols, Sparse *s, long known) {
    size_t nnz = 0;
    if (known >= 0)
        nnz = (size_t)known;
    else
        for (size_t i = 0; i < (size_t)rows * cols; ++i) nnz += M[i] != 0.0;
    s->rows = rows;
    s->cols = cols;
    s->start = take_ints(ar, rows + 1);
    s->col = take_ints(ar, nnz);
    s->val = take(ar, nnz);
    s->mirror = 0;
    if (known >= 0) return;
    int k = 0;
    for (int i = 0; i < rows; ++i) {
        s->start[i] = k;
        for (int j = 0; j < cols; ++j) {
            double v = M[(size_t)i * cols + j];
            if (v != 0.0) {
                s->col[k] = j;
                s->val[k++] = v;
            }
        }
    }
    s->start[rows] = k;
}

/* Whether the last h rows of s are the negated h rows before them (the hard rows' two sides
 * of each dof's box, -dq <= -lower under dq <= upper): then s->mirror = h. */
static void sparse_mirror(Sparse *s, int h) {
    s->mirror = 0;
    if (h <= 0 || 2 * h > s->rows) return;
    int a = s->rows - 2 * h, b = s->rows - h;
    if (s->start[b] - s->start[a] != s->start[s->rows] - s->start[b]) return;
    for (int i = 0; i < h; ++i)
        if (s->start[a + i + 1] - s->start[a + i] != s->start[b + i + 1] - s->start[b + i]) return;
    int shift = s->start[b] - s->start[a];
    for (int p = s->start[a]; p < s->start[b]; ++p)
        if (s->col[p + shift] != s->col[p] || s->val[p + shift] != -s->val[p]) return;
    s->mirror = h;
}

/* out[rows] = M x (a mirrored row: the negated product of its twin, the same number) */
static void sparse_times(const Sparse *s, const double *x, double *out) {
    int stop = s->rows - s->mirror, i = 0;
    for (; i + 1 < stop; i += 2) { /* (two rows' sums side by side, each in its own order) */
        double t = 0.0, u = 0.0;
        int p = s->start[i], q = s->start[i + 1], end = s->start[i + 2];
        int both = q - p < end - q ? q - p : end - q;
        for (int c = 0; c < both; ++c) {
            t += s->val[p + c] * x[s->col[p + c]];
            u += s->val[q + c] * x[s->col[q + c]];
        }
        for (int c = p + both; c < q; ++c) t += s->val[c] * x[s->col[c]];
        for (int c = q + both; c < end; ++c) u += s->val[c] * x[s->col[c]];
        out[i] = t;
        out[i + 1] = u;
    }
    for (; i < stop; ++i) {
        double t = 0.0;
        for (int p = s->start[i]; p < s->start[i + 1]; ++p) t += s->val[p] * x[s->col[p]];
        out[i] = t;
    }
    for (int i = stop; i < s->rows; ++i) out[i] = -out[i - s->mirror];
}

/* y[cols] += t * row i of M */
static void sparse_row_axpy(const Sparse *s, int i, double t, double *y) {
    for (int p = s->start[i]; p < s->start[i + 1]; ++p) y[s->col[p]] += t * s->val[p];
}

/* The thin singular value decomposition M = U diag(s) Vt of a row-major k x r matrix by
 * one-sided Jacobi rotations of its rows; U is k x k (row-major), Vt k x r (rows of unit
 * norm where s > 0), s sorted descending. */
static void svd(Arena *ar, const double *M, int k, int r, double *U, double *s, double *Vt) {
    Mark mk = mark(ar);
    double *G = take(ar, (size_t)k * r), *Uc = take(ar, (size_t)k * k);
    memcpy(G, M, sizeof(double) * k * r);
    for (int i = 0; i < k * k; ++i) Uc[i] = 0.0;
    for (int i = 0; i < k; ++i) Uc[i * k + i] = 1.0; /* Uc: row i is U's column i */
    for (int sweep = 0; sweep < 80; ++sweep) {
        int rotated = 0;
        for (int p = 0; p < k; ++p)
            for (int q = p + 1; q < k; ++q) {
                double *gp = G + (size_t)p * r, *gq = G + (size_t)q * r;
                double alpha = dot(gp, gp, r), beta = dot(gq, gq, r), gamma = dot(gp, gq, r);
                if (gamma == 0.0 || fabs(gamma) <= DBL_EPSILON * sqrt(alpha * beta)) continue;
                rotated = 1;
                double zeta = (beta - alpha) / (2.0 * gamma);
                double t = (zeta >= 0.0 ? 1.0 : -1.0) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
                double c = 1.0 / sqrt(1.0 + t * t), sn = c * t;
                for (int i = 0; i < r; ++i) {
                    double a = gp[i], b = gq[i];
                    gp[i] = c * a - sn * b;
                    gq[i] = sn * a + c * b;
                }
                double *up = Uc + (size_t)p * k, *uq = Uc + (size_t)q * k;
                for (int i = 0; i < k; ++i) {
                    double a = up[i], b = uq[i];
                    up[i] = c * a - sn * b;
                    uq[i] = sn * a + c * b;
                }
            }
        if (!rotated) break;
    }
    int *order = take_ints(ar, k);
    double *norms = take(ar, k);
    for (int i = 0; i < k; ++i) {
        norms[i] = sqrt(dot(G + (size_t)i * r, G + (size_t)i * r, r));
        order[i] = i;
    }
    for (int i = 1; i < k; ++i) { /* insertion sort, descending (stable) */
        int o = order[i], j = i;
        while (j > 0 && norms[order[j - 1]] < norms[o]) {
            order[j] = order[j - 1];
            --j;
        }
        order[j] = o;
    }
    for (int i = 0; i < k; ++i) {
        int o = order[i];
        s[i] = norms[o];
        for (int j = 0; j < r; ++j) Vt[(size_t)i * r + j] = s[i] > 0.0 ? G[(size_t)o * r + j] / s[i] : 0.0;
        for (int j = 0; j < k; ++j) U[(size_t)j * k + i] = Uc[(size_t)o * k + j];
    }
    release(ar, mk);
}

/* svd() of a wide k x r matrix (k <= r) by way of the Householder QR of its transpose,
 * M^T = H R: the Jacobi rotations then work on the k x k R^T = U S W^T, and V = H W (the
 * same decomposition, in k^2 r operations instead of a sweep's k^2 r each). */
static void svd_wide(Arena *ar, const double *M, int k, int r, double *U, double *s, double *Vt) {
    if (k > r || k < 2) {
        svd(ar, M, k, r, U, s, Vt);
        return;
    }
    Mark mk = mark(ar);
    /* T = M^T, kept by its columns (T's column i is M's row i: every loop runs along memory) */
    double *T = take(ar, (size_t)k * r), *V = take(ar, (size_t)k * r), *B = take(ar, (size_t)k * k);
    double *W = take(ar, (size_t)k * k), *beta = take(ar, k), *y = take(ar, r);
    memcpy(T, M, sizeof(double) * k * r);
    for (int j = 0; j < k; ++j) { /* reflector j: v = T[j:, j] (v_j = 1 scaled), beta */
        double *tj = T + (size_t)j * r;
        double norm = 0.0;
        for (int i = j; i < r; ++i) norm += tj[i] * tj[i];
        norm = sqrt(norm);
        double x0 = tj[j];
        if (norm == 0.0) {
            beta[j] = 0.0;
            V[(size_t)j * r + j] = 1.0;
            for (int i = j + 1; i < r; ++i) V[(size_t)j * r + i] = 0.0;
            continue;
        }
        double alpha = x0 >= 0.0 ? -norm : norm, v0 = x0 - alpha;
        double *v = V + (size_t)j * r;
        v[j] = 1.0;
        for (int i = j + 1; i < r; ++i) v[i] = tj[i] / v0;
        beta[j] = -v0 / alpha; /* H = I - beta v v^T */
        tj[j] = alpha;
        for (int i = j + 1; i < r; ++i) tj[i] = 0.0;
        for (int c = j + 1; c < k; ++c) {
            double *tc = T + (size_t)c * r;
            double t = 0.0;
            for (int i = j; i < r; ++i) t += v[i] * tc[i];
            t *= beta[j];
            for (int i = j; i < r; ++i) tc[i] -= t * v[i];
        }
    }
    for (int i = 0; i < k; ++i) /* B = R^T (k x k, lower triangular) */
        for (int j = 0; j < k; ++j) B[(size_t)i * k + j] = j <= i ? T[(size_t)i * r + j] : 0.0;
    svd(ar, B, k, k, U, s, W);
    for (int q = 0; q < k; ++q) { /* V row q = H_0 ... H_{k-1} [w_q; 0] */
        for (int i = 0; i < r; ++i) y[i] = i < k ? W[(size_t)q * k + i] : 0.0;
        for (int j = k - 1; j >= 0; --j) {
            const double *v = V + (size_t)j * r;
            double t = 0.0;
            for (int i = j; i < r; ++i) t += v[i] * y[i];
            t *= beta[j];
            for (int i = j; i < r; ++i) y[i] -= t * v[i];
        }
        memcpy(Vt + (size_t)q * r, y, sizeof(double) * r);
    }
    release(ar, mk);
}

/* The Cholesky factor L (k x k, lower, leading dimension ld) of a k x k Gram matrix S
 * (leading dimension ld; its lower triangle read, as numpy's), from row `from` on (the rows
 * before it already in L).  Returns whether every pivot is positive and, with `strict`, more
 * than DEPENDENT of its diagonal (_cholesky_ok). */
static int cholesky_rows(const double *S, int k, int ld, double *L, int from, int strict) {
    int j = from;
    /* Four rows at a time: their entries left of the four diagonals are independent sums,
     * made side by side as their diagonals' sums over those entries (each in its own order,
     * the same numbers), then the rest of each row in turn. */
    for (; j + 3 < k; j += 4) {
        double *l0 = L + (size_t)j * ld, *l1 = l0 + ld, *l2 = l1 + ld, *l3 = l2 + ld;
        const double *s0 = S + (size_t)j * ld, *s1 = s0 + ld, *s2 = s1 + ld, *s3 = s2 + ld;
        for (int q = 0; q < j; ++q) {
            const double *lq = L + (size_t)q * ld;
            double a = s0[q], b = s1[q], c = s2[q], e = s3[q];
            for (int p = 0; p < q; ++p) {
                double x = lq[p];
                a -= l0[p] * x;
                b -= l1[p] * x;
                c -= l2[p] * x;
                e -= l3[p] * x;
            }
            double pivot = lq[q];
            l0[q] = a / pivot;
            l1[q] = b / pivot;
            l2[q] = c / pivot;
            l3[q] = e / pivot;
        }
        double d[4] = {s0[j], s1[j + 1], s2[j + 2], s3[j + 3]};
        for (int q = 0; q < j; ++q) {
            d[0] -= l0[q] * l0[q];
            d[1] -= l1[q] * l1[q];
            d[2] -= l2[q] * l2[q];
            d[3] -= l3[q] * l3[q];
        }
        double *lt[4] = {l0, l1, l2, l3};
        const double *st[4] = {s0, s1, s2, s3};
        for (int t = 0; t < 4; ++t) {
            double *row = lt[t];
            for (int q = j; q < j + t; ++q) {
                const double *lq = L + (size_t)q * ld;
                double v = st[t][q];
                for (int p = 0; p < q; ++p) v -= row[p] * lq[p];
                row[q] = v / lq[q];
                d[t] -= row[q] * row[q];
            }
            if (!(d[t] > 0.0)) return 0;
            double root = sqrt(d[t]);
            row[j + t] = root;
            if (strict && !(root * root > DEPENDENT * st[t][j + t])) return 0;
        }
    }
    /* Two rows at a time: their entries left of both diagonals are independent sums, made
     * side by side (each in its own order, the same numbers), the second row's last entry
     * and diagonal once the first row is done. */
    for (; j + 1 < k; j += 2) {
        double *lj = L + (size_t)j * ld, *lk = lj + ld;
        const double *sj = S + (size_t)j * ld, *sk = sj + ld;
        for (int q = 0; q < j; ++q) {
            const double *lq = L + (size_t)q * ld;
            double v = sj[q], w = sk[q];
            for (int p = 0; p < q; ++p) {
                v -= lj[p] * lq[p];
                w -= lk[p] * lq[p];
            }
            lj[q] = v / lq[q];
            lk[q] = w / lq[q];
        }
        double d = sj[j];
        for (int q = 0; q < j; ++q) d -= lj[q] * lj[q];
        if (!(d > 0.0)) return 0;
        double root = sqrt(d);
        lj[j] = root;
        if (strict && !(root * root > DEPENDENT * sj[j])) return 0;
        double v = sk[j];
        for (int p = 0; p < j; ++p) v -= lk[p] * lj[p];
        lk[j] = v / root;
        double e = sk[j + 1];
        for (int q = 0; q <= j; ++q) e -= lk[q] * lk[q];
        if (!(e > 0.0)) return 0;
        double next = sqrt(e);
        lk[j + 1] = next;
        if (strict && !(next * next > DEPENDENT * sk[j + 1])) return 0;
    }
    for (; j < k; ++j) {
        const double *lj = L + (size_t)j * ld;
        for (int q = 0; q < j; ++q) {
            double v = S[(size_t)j * ld + q];
            const double *lq = L + (size_t)q * ld;
            for (int p = 0; p < q; ++p) v -= lj[p] * lq[p];
            L[(size_t)j * ld + q] = v / lq[q];
        }
        double d = S[(size_t)j * ld + j];
        for (int q = 0; q < j; ++q) d -= lj[q] * lj[q];
        if (!(d > 0.0)) return 0;
        double root = sqrt(d);
        L[(size_t)j * ld + j] = root;
        if (strict && !(root * root > DEPENDENT * S[(size_t)j * ld + j])) return 0;
    }
    return 1;
}

/* The Cholesky factor of S with row and column j deleted, from S's factor L (k x k, lower,
 * leading dimension ld) in place: L's row j deleted, the rows below it moved up, and the
 * lower triangle restored by Givens rotations of columns (c, c+1) for c = j .. k-2 (each
 * keeps L L^T, and the diagonal positive): 3 (k-j)^2 operations instead of the
 * (k^3 - j^3) / 6 of factoring the rows from j again. */
static void cholesky_drop(double *L, int k, int ld, int j) {
    for (int i = j; i + 1 < k; ++i)
        memcpy(L + (size_t)i * ld, L + (size_t)(i + 1) * ld, sizeof(double) * (i + 2));
    for (int c = j; c + 1 < k; ++c) {
        double *lc = L + (size_t)c * ld;
        double a = lc[c], b = lc[c + 1]; /* b: the moved row's diagonal, positive */
        double h = sqrt(a * a + b * b);
        double cs = a / h, sn = b / h;
        lc[c] = h;
        lc[c + 1] = 0.0;
        for (int i = c + 1; i + 1 < k; ++i) {
            double *li = L + (size_t)i * ld;
            double x = li[c], y = li[c + 1];
            li[c] = cs * x + sn * y;
            li[c + 1] = cs * y - sn * x;
        }
    }
}

/* y = L^-1 v for a lower triangular L (k x k, leading dimension ld). */
static void cholesky_forward(const double *L, int k, int ld, const double *v, double *y) {
    for (int i = 0; i < k; ++i) { /* (as cholesky_rows makes a row: L y = v, the same sums) */
        double t = v[i];
        const double *li = L + (size_t)i * ld;
        for (int j = 0; j < i; ++j) t -= li[j] * y[j];
        y[i] = t / li[i];
    }
}

/* x = L^-T x in place (by L's rows, each read along memory). */
static void cholesky_back(const double *L, int k, int ld, double *x) {
    for (int i = k - 1; i >= 0; --i) {
        const double *li = L + (size_t)i * ld;
        double xi = x[i] / li[i];
        x[i] = xi;
        for (int j = 0; j < i; ++j) x[j] -= li[j] * xi;
    }
}

/* x = S^-1 v as cholesky_solve, the forward part L^-1 v kept in y (a row bordering S with
 * v has it for its factor's row: cholesky_append). */
static void cholesky_solve_kept(const double *S, const double *L, int k, int ld,
                                const double *v, double *x, double *y) {
    cholesky_forward(L, k, ld, v, y);
    if (k == 1) {
        x[0] = v[0] / S[0];
        return;
    }
    memcpy(x, y, sizeof(double) * k);
    cholesky_back(L, k, ld, x);
}

/* x = S^-1 v = (L L^T)^-1 v for the Cholesky factor L of S (both k x k, leading dimension ld);
 * one row: v / S, the one division LU makes (a row's step then ends on its bound as exactly). */
static void cholesky_solve(const double *S, const double *L, int k, int ld, const double *v,
                           double *x) {
    if (k == 1) {
        x[0] = v[0] / S[0];
        return;
    }
    cholesky_forward(L, k, ld, v, x);
    cholesky_back(L, k, ld, x);
}

/* The factor L of k rows (ld) extended by the row bordering S with v and `whole`, from
 * y = L^-1 v (cholesky_solve_kept): the numbers cholesky_rows makes.  Whether its pivot is
 * positive. */
static int cholesky_append(double *L, int k, int ld, const double *y, double whole) {
    double *lk = L + (size_t)k * ld, d = whole;
    for (int q = 0; q < k; ++q) {
        lk[q] = y[q];
        d -= y[q] * y[q];
    }
    if (!(d > 0.0)) return 0;
    lk[k] = sqrt(d);
    return 1;
}

/* Whether a k x k Gram matrix (leading dimension ld) has a Cholesky factor with every pivot
 * more than DEPENDENT of its diagonal (numpy reads the lower triangle); the factor in L
 * (leading dimension ld; NULL: scratch). */
static int cholesky_ok(Arena *ar, const double *S, int k, int ld, double *L) {
    if (k == 0) return 1;
    Mark mk = mark(ar);
    if (!L) L = take(ar, (size_t)k * ld);
    int ok = cholesky_rows(S, k, ld, L, 0, 1);
    release(ar, mk);
    return ok;
}

/* Which rows of a Gram matrix to keep so the kept ones are independent (active_set's
 * _independent_rows: Schur complements, pivot > DEPENDENT * diagonal). */
static void independent_rows(Arena *ar, const double *S, int k, int ld, unsigned char *keep) {
    Mark mk = mark(ar);
    double *C = take(ar, (size_t)k * k), *col = take(ar, k), *row = take(ar, k);
    for (int i = 0; i < k; ++i)
        for (int j = 0; j < k; ++j) C[(size_t)i * k + j] = S[(size_t)i * ld + j];
    for (int q = 0; q < k; ++q) {
        double pivot = C[(size_t)q * k + q], diag = S[(size_t)q * ld + q];
        keep[q] = 0;
        if (diag > 0.0 && pivot > DEPENDENT * diag) {
            keep[q] = 1;
            for (int i = 0; i < k; ++i) {
                col[i] = C[(size_t)i * k + q];
                row[i] = C[(size_t)q * k + i] / pivot;
            }
            for (int i = 0; i < k; ++i)
                for (int j = 0; j < k; ++j) C[(size_t)i * k + j] -= col[i] * row[j];
        }
    }
    release(ar, mk);
}

/* x = S^-1 v for a k x k matrix (leading dimension ld): LU with partial pivoting, or the
 * minimum-norm least-squares solution (singular values below eps k s_max left out) when a
 * pivot is exactly zero, as numpy.linalg.solve and its lstsq fallback. */
static void solve(Arena *ar, const double *S, int k, int ld, const double *v, double *x) {
    if (k == 0) return;
    Mark mk = mark(ar);
    double *A = take(ar, (size_t)k * k), *b = take(ar, k);
    for (int i = 0; i < k; ++i) {
        for (int j = 0; j < k; ++j) A[(size_t)i * k + j] = S[(size_t)i * ld + j];
        b[i] = v[i];
    }
    int singular = 0;
    for (int c = 0; c < k; ++c) {
        int p = c;
        for (int i = c + 1; i < k; ++i)
            if (fabs(A[(size_t)i * k + c]) > fabs(A[(size_t)p * k + c])) p = i;
        if (A[(size_t)p * k + c] == 0.0) {
            singular = 1;
            break;
        }
        if (p != c) {
            for (int j = 0; j < k; ++j) {
                double t = A[(size_t)c * k + j];
                A[(size_t)c * k + j] = A[(size_t)p * k + j];
                A[(size_t)p * k + j] = t;
            }
            double t = b[c];
            b[c] = b[p];
            b[p] = t;
        }
        for (int i = c + 1; i < k; ++i) {
            double f = A[(size_t)i * k + c] / A[(size_t)c * k + c];
            if (f == 0.0) continue;
            for (int j = c + 1; j < k; ++j) A[(size_t)i * k + j] -= f * A[(size_t)c * k + j];
            b[i] -= f * b[c];
        }
    }
    if (!singular) {
        for (int i = k - 1; i >= 0; --i) {
            double t = b[i];
            for (int j = i + 1; j < k; ++j) t -= A[(size_t)i * k + j] * x[j];
            x[i] = t / A[(size_t)i * k + i];
        }
    } else {
        double *B = take(ar, (size_t)k * k), *U = take(ar, (size_t)k * k), *s = take(ar, k);
        double *Vt = take(ar, (size_t)k * k);
        for (int i = 0; i < k; ++i)
            for (int j = 0; j < k; ++j) B[(size_t)i * k + j] = S[(size_t)i * ld + j];
        svd(ar, B, k, k, U, s, Vt);
        double cut = DBL_EPSILON * k * s[0];
        for (int j = 0; j < k; ++j) x[j] = 0.0;
        for (int i = 0; i < k; ++i) {
            if (!(s[i] > cut)) continue;
            double t = 0.0;
            for (int j = 0; j < k; ++j) t += U[(size_t)j * k + i] * v[j];
            axpy(t / s[i], Vt + (size_t)i * k, x, k);
        }
    }
    release(ar, mk);
}

/* ---- one level's QP (active_set._LevelQP) ---- */

typedef struct {
    Arena *ar;
    int r, m;
    const double *AB;   /* m x r */
    const Sparse *ABs;  /* AB by its nonzeros, for AB y */
    const double *Q;    /* nq x r: the pins (P = I - Q^T Q); nq == 0: P is None */
    int nq;
    const double *zu;   /* r */
    int identity;       /* H^-1 = I (the joint-space level) */
    int rank;
    const double *Vr, *c;
    double null_;
    double *AP, *HA;    /* m x r: rows within P and their H^-1 images, once known */
    double *azu;        /* m: AP_i . zu of the known rows */
    double *pu, *pw;    /* m x r: Q AB_i and Q HA_i of the known rows (their first nq) */
    int by_pins;        /* the Gram entries by way of the pins (gram_entry) */
    unsigned char *known, *shrt;
    double *tq;         /* scratch, r */
    int *slot, *order;  /* each known row's place in G, and the rows by place */
    double *G;          /* m x m: G[slot i][slot j] = AP_i . HA_j among the known rows */
    int nc;
} QP;

static void project(const QP *qp, double *x) {
    int r = qp->r;
    dots(x, qp->Q, NULL, qp->nq, r, qp->tq);
    minus_rows(qp->tq, qp->Q, NULL, qp->nq, r, x);
}

/* Hard row i within P: its products with the pins by its nonzeros (a box row is one dof's
 * row of the basis, mostly zeros). */
static void qp_row(const QP *qp, int i, double *out) {
    int r = qp->r;
    const Sparse *s = qp->ABs;
    memcpy(out, qp->AB + (size_t)i * r, sizeof(double) * r);
    for (int k = 0; k < qp->nq; ++k) {
        const double *qk = qp->Q + (size_t)k * r;
        double t = 0.0;
        for (int p = s->start[i]; p < s->start[i + 1]; ++p) t += s->val[p] * qk[s->col[p]];
        qp->tq[k] = t;
    }
    minus_rows(qp->tq, qp->Q, NULL, qp->nq, r, out);
}

static void qp_hinv(const QP *qp, const double *a, double *out) {
    int r = qp->r;
    if (qp->identity) {
        memcpy(out, a, sizeof(double) * r);
        return;
    }
    dots(a, qp->Vr, NULL, qp->rank, r, qp->tq);
    for (int k = 0; k < qp->rank; ++k) qp->tq[k] = qp->c[k] * qp->tq[k];
    for (int i = 0; i < r; ++i) out[i] = a[i] / qp->null_;
    minus_rows(qp->tq, qp->Vr, NULL, qp->rank, r, out);
}

/* AP_i . HA_j of two rows whose pu and pw are known, by way of the pins: AP_i = AB_i - Q^T
 * (Q AB_i), so AP_i . HA_j = AB_i . HA_j - (Q AB_i) . (Q HA_j): AB_i's nonzeros (a box
 * row's one) and nq products instead of r (the same number to the round-off of AP_i). */
static double gram_entry(const QP *qp, int i, int j) {
    const Sparse *s = qp->ABs;
    const double *hj = qp->HA + (size_t)j * qp->r;
    double t = 0.0;
    for (int p = s->start[i]; p < s->start[i + 1]; ++p) t += s->val[p] * hj[s->col[p]];
    if (qp->nq)
        t -= dot(qp->pu + (size_t)i * qp->r, qp->pw + (size_t)j * qp->r, qp->nq);
    return t;
}

/* Rows W within P and their H^-1 images, computed once per level; whether a new one is
 * (nearly) outside this level's freedom. */
static int qp_cache(QP *qp, const int *W, int n) {
    int r = qp->r, nq = qp->nq, any = 0;
    for (int q = 0; q < n; ++q) {
        int i = W[q];
        if (qp->known[i]) continue;
        double *a = qp->AP + (size_t)i * r, *ha = qp->HA + (size_t)i * r;
        qp_row(qp, i, a);
        if (qp->by_pins) memcpy(qp->pu + (size_t)i * r, qp->tq, sizeof(double) * nq);
        qp_hinv(qp, a, ha);
        if (qp->by_pins) dots(ha, qp->Q, NULL, nq, r, qp->pw + (size_t)i * r);
        qp->azu[i] = dot(a, qp->zu, r);
        qp->known[i] = 1;
        qp->shrt[i] = dot(a, a, r) < SHORT * SHORT;
        any |= qp->shrt[i];
        int k = qp->nc++, m = qp->m;
        qp->slot[i] = k;
        qp->order[k] = i;
        /* (H^-1 symmetric: AP_i . HA_j = AP_j . HA_i, one product for both entries) */
        const double *HA = qp->HA;
        int s = 0;
        if (qp->by_pins) {
            for (; s <= k; ++s)
                qp->G[(size_t)k * m + s] = qp->G[(size_t)s * m + k] =
                    gram_entry(qp, i, qp->order[s]);
            continue;
        }
        for (; s + 4 <= k + 1; s += 4) { /* (four known rows at a time: the same products) */
            const int *o = qp->order + s;
            double row[4];
            dot4(a, HA + (size_t)o[0] * r, HA + (size_t)o[1] * r, HA + (size_t)o[2] * r,
                 HA + (size_t)o[3] * r, r, row);
            for (int t = 0; t < 4; ++t)
                qp->G[(size_t)k * m + s + t] = qp->G[(size_t)(s + t) * m + k] = row[t];
        }
        for (; s <= k; ++s)
            qp->G[(size_t)k * m + s] = qp->G[(size_t)s * m + k] =
                dot(a, HA + (size_t)qp->order[s] * r, r);
    }
    return any;
}

/* AP_i . HA_j of two known rows. */
static double cached(const QP *qp, int i, int j) {
    return qp->G[(size_t)qp->slot[i] * qp->m + qp->slot[j]];
}

/* out[m] = AB y */
static void ab_times(const QP *qp, const double *y, double *out) { sparse_times(qp->ABs, y, out); }

/* Order-keeping de-duplication of n rows into out; returns the count. */
static int unique(const int *W, int n, int *out) {
    int k = 0;
    for (int q = 0; q < n; ++q) {
        int dup = 0;
        for (int j = 0; j < k && !dup; ++j) dup = out[j] == W[q];
        if (!dup) out[k++] = W[q];
    }
    return k;
}

/* Gram matrix S (ld) of cached rows W: S_ij = AP_i . HA_j, its rows from `from` on. */
static void gram_rows(const QP *qp, const int *W, int n, double *S, int ld, int from) {
    for (int i = from; i < n; ++i) {
        const double *g = qp->G + (size_t)qp->slot[W[i]] * qp->m;
        double *out = S + (size_t)i * ld;
        for (int j = 0; j < n; ++j) out[j] = g[qp->slot[W[j]]];
    }
}

static void gram(const QP *qp, const int *W, int n, double *S, int ld) {
    gram_rows(qp, W, n, S, ld, 0);
}

static void compress_square(double *S, int n, int ld, const unsigned char *keep) {
    int a = 0;
    for (int i = 0; i < n; ++i) {
        if (!keep[i]) continue;
        int b = 0;
        for (int j = 0; j < n; ++j)
            if (keep[j]) S[(size_t)a * ld + b++] = S[(size_t)i * ld + j];
        ++a;
    }
}

static int compress_ints(int *W, int n, const unsigned char *keep) {
    int a = 0;
    for (int i = 0; i < n; ++i)
        if (keep[i]) W[a++] = W[i];
    return a;
}

static int compress_doubles(double *v, int n, const unsigned char *keep) {
    int a = 0;
    for (int i = 0; i < n; ++i)
        if (keep[i]) v[a++] = v[i];
    return a;
}

static double tolerance(double slack) { return ROUND * (1.0 + fabs(slack)); }

/* y = zu - sum mu_j HA[W_j] */
static void from_multipliers(const QP *qp, const int *W, int n, const double *mu, double *y) {
    memcpy(y, qp->zu, sizeof(double) * qp->r);
    minus_rows(mu, qp->HA, W, n, qp->r, y);
}

static int same_set(const int *a, int na, const int *b, int nb) {
    if (na != nb) return 0;
    for (int i = 0; i < na; ++i) {
        int found = 0;
        for (int j = 0; j < nb && !found; ++j) found = a[i] == b[j];
        if (!found) return 0;
    }
    return 1;
}

typedef struct {
    int found, iterations;
    int nW, nbest, ndual;
    int *W, *best, *dual; /* capacity m each */
    double *y, *left;     /* when found */
} Prediction;

/* The last factor L (leading dimension ld) of the rows F (nF, in order) made the factor of
 * W's first rows: F's rows not in W deleted from it (cholesky_drop) while W begins with F's
 * other rows in their order, unless factoring those rows again costs less.  Returns how
 * many of W's first rows L now holds (F: the rows it holds, updated); inW: m flags, zero
 * on entry and on return. */
static int refactor_from(double *L, int ld, int *F, int nF, const int *W, int nW,
                         unsigned char *inW) {
    for (int q = 0; q < nW; ++q) inW[W[q]] = 1;
    /* the plan: F's rows matched to W's first ones, the others deleted, until W's order
     * departs from F's (or F ends); the rotations' cost against factoring again */
    int i = 0, q = 0, first = -1, rows = nF;
    double rotations = 0.0, needed = 0.0; /* (deleting the rows after the last match: free) */
    for (; i < nF; ++i) {
        if (q < nW && F[i] == W[q]) {
            ++q;
            needed = rotations;
        } else if (!inW[F[i]]) {
            if (first < 0) first = q;
            rotations += 3.0 * (double)(rows - q) * (double)(rows - q);
            --rows;
        } else {
            break;
        }
    }
    int held = q;
    if (first >= 0) {
        double n3 = (double)nW * nW * nW, again = (n3 - (double)first * first * first) / 6.0;
        double after = (n3 - (double)held * held * held) / 6.0;
        if (needed + after >= again) held = first;
    }
    if (held > (first < 0 ? -1 : first)) { /* the deletions, in order */
        int k = nF, at = 0;
        for (int t = 0; t < i && at < held; ++t) {
            if (inW[F[t]] && F[t] == W[at]) {
                F[at++] = F[t];
            } else {
                cholesky_drop(L, k, ld, at);
                --k;
            }
        }
    }
    for (int t = 0; t < nW; ++t) inW[W[t]] = 0;
    return held;
}

/* The primal-dual predictor (_LevelQP._predict). */
static void predict(QP *qp, const double *slack, const int *seeds, int nseeds, int adds,
                    Prediction *out) {
    Arena *ar = qp->ar;
    int m = qp->m, r = qp->r;
    Mark mk = mark(ar);
    int *W = take_ints(ar, m), *next = take_ints(ar, m), *violated = take_ints(ar, m);
    int *seen = take_ints(ar, (size_t)m * (PREDICT_CAP + 1)), seen_n[PREDICT_CAP + 1];
    int nseen = 0;
    double *S = take(ar, (size_t)m * m), *rhs = take(ar, m), *mu = take(ar, m);
    double *y = take(ar, r), *moved = take(ar, m), *over = take(ar, m), *L = take(ar, (size_t)m * m);
    unsigned char *keep = (unsigned char *)take_ints(ar, m);
    int *factored_W = take_ints(ar, m), nL = 0; /* the rows whose factor L holds, in order */
    unsigned char *inW = (unsigned char *)take_ints(ar, m);
    memset(inW, 0, m);
    int nW = unique(seeds, nseeds, W);
    double least = INFINITY, growth = INFINITY;
    out->found = 0;
    out->nbest = unique(seeds, nseeds, out->best);
    out->ndual = 0;
    int it = 0;
    while (it < PREDICT_CAP) {
        ++it;
        memcpy(seen + (size_t)nseen * m, W, sizeof(int) * nW);
        seen_n[nseen++] = nW;
        if (qp_cache(qp, W, nW)) {
            for (int q = 0; q < nW; ++q) keep[q] = !qp->shrt[W[q]];
            nW = compress_ints(W, nW, keep);
        }
        if (nW) {
            int same = refactor_from(L, m, factored_W, nL, W, nW, inW);
            gram_rows(qp, W, nW, S, m, same); /* (the rows the factor lacks) */
            S[0] = cached(qp, W[0], W[0]);
            int factored = cholesky_rows(S, nW, m, L, same, 1);
            nL = 0;
            if (factored) {
                memcpy(factored_W, W, sizeof(int) * nW);
                nL = nW;
            } else {
                gram(qp, W, nW, S, m);
                independent_rows(ar, S, nW, m, keep);
                compress_square(S, nW, m, keep);
                nW = compress_ints(W, nW, keep);
            }
            for (int q = 0; q < nW; ++q) rhs[q] = qp->azu[W[q]] - slack[W[q]];
            if (factored) /* (the factor the check made: S symmetric positive definite) */
                cholesky_solve(S, L, nW, m, rhs, mu);
            else
                solve(ar, S, nW, m, rhs, mu);
            from_multipliers(qp, W, nW, mu, y);
        } else {
            memcpy(y, qp->zu, sizeof(double) * r);
        }
        ab_times(qp, y, moved);
        for (int i = 0; i < m; ++i) over[i] = qp->shrt[i] ? -INFINITY : moved[i] - slack[i];
        for (int q = 0; q < nW; ++q) over[W[q]] = -INFINITY;
        int nv = 0;
        for (int i = 0; i < m; ++i)
            if (over[i] > tolerance(slack[i])) violated[nv++] = i;
        int all_positive = 1, all_nonnegative = 1;
        for (int q = 0; q < nW; ++q) {
            all_positive &= mu[q] > 0.0;
            all_nonnegative &= mu[q] >= 0.0;
        }
        if (all_positive) {
            if (!nv) {
                out->found = 1;
                out->nW = out->nbest = out->ndual = nW;
                memcpy(out->W, W, sizeof(int) * nW);
                memcpy(out->best, W, sizeof(int) * nW);
                memcpy(out->dual, W, sizeof(int) * nW);
                memcpy(out->y, y, sizeof(double) * r);
                for (int i = 0; i < m; ++i) out->left[i] = slack[i] - moved[i];
                out->iterations = it;
                release(ar, mk);
                return;
            }
            out->ndual = nW;
            memcpy(out->dual, W, sizeof(int) * nW);
        } else if (all_nonnegative) {
            out->ndual = nW;
            memcpy(out->dual, W, sizeof(int) * nW);
        }
        int nkept = 0;
        for (int q = 0; q < nW; ++q)
            if (mu[q] > 0.0) next[nkept++] = W[q];
        double worst = 0.0;
        for (int q = 0; q < nv; ++q)
            if (q == 0 || over[violated[q]] > worst) worst = over[violated[q]];
        if (worst > DIVERGE * growth) break;
        if (worst <= least) {
            least = worst;
            out->nbest = nkept;
            memcpy(out->best, next, sizeof(int) * nkept);
        }
        if (worst > 0.0 && worst < growth) growth = worst;
        /* the `adds` most violated join, most violated first (ties: lower row first) */
        for (int q = 1; q < nv; ++q) {
            int v = violated[q], j = q;
            while (j > 0 && over[violated[j - 1]] < over[v]) {
                violated[j] = violated[j - 1];
                --j;
            }
            violated[j] = v;
        }
        int n = nkept;
        for (int q = 0; q < nv && q < adds; ++q) next[n++] = violated[q];
        memcpy(W, next, sizeof(int) * n);
        nW = n;
        int cycle = 0;
        for (int s = 0; s < nseen && !cycle; ++s)
            cycle = same_set(W, nW, seen + (size_t)s * m, seen_n[s]);
        if (cycle) break;
    }
    out->iterations = it;
    release(ar, mk);
}

/* Whether the Cholesky factor L of S (k x k, leading dimension ld) has every pivot more
 * than DEPENDENT of its diagonal (cholesky_rows' strict test on a factor already made). */
static int pivots_ok(const double *S, const double *L, int k, int ld) {
    for (int j = 0; j < k; ++j) {
        double root = L[(size_t)j * ld + j];
        if (!(root > 0.0) || !(root * root > DEPENDENT * S[(size_t)j * ld + j])) return 0;
    }
    return 1;
}

/* The rows q with !keep[q] deleted from the factor L of k rows (cholesky_drop, the last
 * first). */
static void cholesky_keep(double *L, int k, int ld, const unsigned char *keep) {
    for (int q = k - 1; q >= 0; --q)
        if (!keep[q]) cholesky_drop(L, k--, ld, q);
}

/* The dual multipliers' start (_LevelQP._dual_start): W filtered in place; returns its size,
 * mu and S (ld m) filled.  L (ld m): S's Cholesky factor, its first *nL rows those of W's
 * first rows on entry (extended to all of W), of all of W on return (else *nL = 0). */
static int dual_start(QP *qp, int *W, int nW, const double *slack, int fresh, double *mu,
                      double *S, double *L, int *nL) {
    Arena *ar = qp->ar;
    int m = qp->m, given = *nL;
    *nL = 0;
    if (!nW) return 0;
    Mark mk = mark(ar);
    unsigned char *keep = (unsigned char *)take_ints(ar, m);
    double *rhs = take(ar, m);
    gram(qp, W, nW, S, m);
    /* (the factor given extended by W's other rows; made afresh should that fail) */
    int factored = given > 0 && given <= nW && pivots_ok(S, L, given, m) &&
                   cholesky_rows(S, nW, m, L, given, 1);
    if (!factored) factored = cholesky_ok(ar, S, nW, m, L);
    if (!factored) {
        independent_rows(ar, S, nW, m, keep);
        compress_square(S, nW, m, keep);
        nW = compress_ints(W, nW, keep);
    }
    for (int q = 0; q < nW; ++q) rhs[q] = qp->azu[W[q]] - slack[W[q]];
    if (fresh) {
        if (factored) {
            cholesky_solve(S, L, nW, m, rhs, mu);
            *nL = nW;
        } else {
            solve(ar, S, nW, m, rhs, mu);
        }
        release(ar, mk);
        return nW;
    }
    for (int round = 0; round < 2; ++round) {
        if (factored)
            cholesky_solve(S, L, nW, m, rhs, mu);
        else
            solve(ar, S, nW, m, rhs, mu);
        int ok = 1;
        for (int q = 0; q < nW; ++q) {
            keep[q] = mu[q] >= 0.0;
            ok &= keep[q];
        }
        if (ok) {
            if (factored) *nL = nW;
            release(ar, mk);
            return nW;
        }
        if (factored) cholesky_keep(L, nW, m, keep);
        compress_square(S, nW, m, keep);
        compress_doubles(rhs, nW, keep);
        nW = compress_ints(W, nW, keep);
    }
    release(ar, mk);
    return 0;
}

/* The dual active set of Goldfarb and Idnani (_LevelQP._dual); W (capacity m) in: the
 * start, out: the working set; returns whether it ended at the KKT point. */
static int dual(QP *qp, const double *slack, int *W, int *nW_io, int cap, double *y,
                int *changes_out) {
    Arena *ar = qp->ar;
    int m = qp->m, r = qp->r;
    Mark mk = mark(ar);
    double *S = take(ar, (size_t)m * m), *mu = take(ar, m + 1), *over = take(ar, m);
    double *v = take(ar, m), *rr = take(ar, m), *z = take(ar, r), *abz = take(ar, m);
    double *left = take(ar, m);
    unsigned char *inW = (unsigned char *)take_ints(ar, m);
    unsigned char *implied = (unsigned char *)take_ints(ar, m);
    unsigned char *keep = (unsigned char *)take_ints(ar, m);
    int *tmp = take_ints(ar, m);
    double *L = take(ar, (size_t)m * m); /* S's Cholesky factor, its first nL rows */
    double *fw = take(ar, m);            /* L^-1 v of the row joining */
    int nL = 0;
    int nW = unique(W, *nW_io, tmp);
    memcpy(W, tmp, sizeof(int) * nW);
    qp_cache(qp, W, nW);
    for (int q = 0; q < nW; ++q) keep[q] = !qp->shrt[W[q]];
    nW = compress_ints(W, nW, keep);
    int changes = 0, done = 0;
    for (int round = 0; round < 3; ++round) {
        nW = dual_start(qp, W, nW, slack, 0, mu, S, L, &nL);
        if (nW)
            from_multipliers(qp, W, nW, mu, y);
        else
            memcpy(y, qp->zu, sizeof(double) * r);
        ab_times(qp, y, over);
        for (int i = 0; i < m; ++i) {
            over[i] -= slack[i];
            inW[i] = 0;
            implied[i] = 0;
        }
        for (int q = 0; q < nW; ++q) {
            over[W[q]] = 0.0;
            inW[W[q]] = 1;
        }
        int count = 0;
        for (int i = 0; i < m; ++i) count += over[i] > tolerance(slack[i]) && !inW[i] && !qp->shrt[i];
        if (count > cap - changes) goto stop;
        for (;;) {
            int p = -1;
            double best = -INFINITY;
            for (int i = 0; i < m; ++i) {
                double cand = inW[i] || qp->shrt[i] || implied[i] ? -INFINITY
                                                                   : over[i] - tolerance(slack[i]);
                if (p < 0 || cand > best) {
                    best = cand;
                    p = i;
                }
            }
            if (!(best > 0.0)) break;
            if (changes >= cap) goto stop;
            qp_cache(qp, &p, 1);
            if (qp->shrt[p]) goto stop;
            const double *a = qp->AP + (size_t)p * r, *ha = qp->HA + (size_t)p * r;
            double whole = cached(qp, p, p), mu_p = 0.0;
            for (;;) {
                memcpy(z, ha, sizeof(double) * r);
                if (nW) {
                    for (int q = 0; q < nW; ++q) v[q] = cached(qp, p, W[q]);
                    /* (S changes by a row joining or leaving: its factor is extended by
                     * the new row, or has the leaving row deleted, cholesky_drop) */
                    if (nL >= 0 && nL < nW && !cholesky_rows(S, nW, m, L, nL, 0)) nL = -1;
                    if (nL >= 0) {
                        nL = nW;
                        cholesky_solve_kept(S, L, nW, m, v, rr, fw);
                    } else {
                        solve(ar, S, nW, m, v, rr);
                    }
                    minus_rows(rr, qp->HA, W, nW, r, z);
                }
                double curv = dot(a, z, r);
                double full = curv > DEPENDENT * whole ? over[p] / curv : INFINITY;
                double big = 0.0;
                for (int q = 0; q < nW; ++q)
                    if (fabs(rr[q]) > big) big = fabs(rr[q]);
                double part = INFINITY;
                int j = -1;
                for (int q = 0; q < nW; ++q) {
                    if (!(rr[q] > 1e-14 * (1.0 + big))) continue;
                    double ratio = mu[q] / rr[q];
                    if (j < 0 || ratio < part) {
                        part = ratio;
                        j = q;
                    }
                }
                if (j >= 0 && part < 0.0) part = 0.0;
                double t = full < part ? full : part;
                if (!isfinite(t)) {
                    if (over[p] > ILL) goto stop;
                    implied[p] = 1;
                    break;
                }
                if (isfinite(full) && t > 0.0) {
                    axpy(-t, z, y, r);
                    ab_times(qp, z, abz);
                    axpy(-t, abz, over, m);
                }
                for (int q = 0; q < nW; ++q) mu[q] -= t * rr[q];
                mu_p += t;
                ++changes;
                if (t == full) { /* p reaches its bound: it joins (S bordered) */
                    for (int q = 0; q < nW; ++q) {
                        S[(size_t)q * m + nW] = S[(size_t)nW * m + q] = v[q];
                        if (mu[q] < 0.0) mu[q] = 0.0;
                    }
                    S[(size_t)nW * m + nW] = whole;
                    if (nL == nW && cholesky_append(L, nW, m, fw, whole)) ++nL;
                    W[nW] = p;
                    mu[nW] = mu_p;
                    ++nW;
                    inW[p] = 1;
                    over[p] = 0.0;
                    break;
                }
                for (int q = 0; q < nW; ++q) keep[q] = q != j;
                if (nL > j) { /* row j leaves the factor too (rotations) */
                    cholesky_drop(L, nL, m, j);
                    --nL;
                }
                compress_square(S, nW, m, keep);
                inW[W[j]] = 0;
                compress_doubles(mu, nW, keep);
                nW = compress_ints(W, nW, keep);
                for (int q = 0; q < nW; ++q)
                    if (mu[q] < 0.0) mu[q] = 0.0;
                if (changes >= cap) goto stop;
            }
        }
        /* the answer afresh from its working set: accepted if it is the KKT point */
        if (nL < 0) nL = 0;
        nW = dual_start(qp, W, nW, slack, 1, mu, S, L, &nL);
        if (nW)
            from_multipliers(qp, W, nW, mu, y);
        else
            memcpy(y, qp->zu, sizeof(double) * r);
        ab_times(qp, y, left);
        for (int i = 0; i < m; ++i) left[i] = slack[i] - left[i];
        double big = 0.0;
        for (int q = 0; q < nW; ++q) {
            if (left[W[q]] < 0.0) left[W[q]] = 0.0;
            if (fabs(mu[q]) > big) big = fabs(mu[q]);
        }
        double least = -1e-12 * (big > 1.0 ? big : 1.0);
        int ok = 1;
        for (int i = 0; i < m && ok; ++i) ok = left[i] >= -(implied[i] ? ILL : tolerance(slack[i]));
        for (int q = 0; q < nW && ok; ++q) ok = mu[q] >= least;
        if (ok) {
            done = 1;
            goto stop;
        }
    }
stop:
    *nW_io = nW;
    *changes_out = changes;
    release(ar, mk);
    return done;
}

/* A working set with its rows within P, their H^-1 images and Gram matrix (_Working). */
typedef struct {
    int n;
    int *W;
    double *AW, *X, *S; /* m x r, m x r, m x m (ld m) */
    double *L;          /* m x m (ld m): S's Cholesky factor, its first nL rows (-1: none) */
    int nL;
} Working;

static void ws_init(QP *qp, Working *ws, const int *W, int n) {
    int r = qp->r, m = qp->m;
    Arena *ar = qp->ar;
    ws->W = take_ints(ar, m);
    ws->AW = take(ar, (size_t)m * r);
    ws->X = take(ar, (size_t)m * r);
    ws->S = take(ar, (size_t)m * m);
    ws->L = take(ar, (size_t)m * m);
    ws->nL = 0;
    ws->n = n;
    memcpy(ws->W, W, sizeof(int) * n);
    qp_cache(qp, W, n);
    for (int q = 0; q < n; ++q) {
        memcpy(ws->AW + (size_t)q * r, qp->AP + (size_t)W[q] * r, sizeof(double) * r);
        memcpy(ws->X + (size_t)q * r, qp->HA + (size_t)W[q] * r, sizeof(double) * r);
    }
    gram(qp, W, n, ws->S, m);
}

static void ws_grow(const QP *qp, Working *ws, int i, const double *a, const double *ha,
                    const double *v, double whole) {
    int r = qp->r, m = qp->m, n = ws->n;
    ws->W[n] = i;
    memcpy(ws->AW + (size_t)n * r, a, sizeof(double) * r);
    memcpy(ws->X + (size_t)n * r, ha, sizeof(double) * r);
    for (int q = 0; q < n; ++q) ws->S[(size_t)q * m + n] = ws->S[(size_t)n * m + q] = v[q];
    ws->S[(size_t)n * m + n] = whole;
    ws->n = n + 1;
}

/* S's factor made for all of ws's rows (extended from its first nL); whether there is one. */
static int ws_factor(const QP *qp, Working *ws) {
    if (ws->nL < 0) return 0;
    if (ws->nL < ws->n && !cholesky_rows(ws->S, ws->n, qp->m, ws->L, ws->nL, 0)) {
        ws->nL = -1;
        return 0;
    }
    ws->nL = ws->n;
    return 1;
}

static void ws_keep(const QP *qp, Working *ws, const unsigned char *keep) {
    int r = qp->r, a = 0;
    for (int q = 0; q < ws->n; ++q) {
        if (!keep[q]) continue;
        if (a != q) {
            memmove(ws->AW + (size_t)a * r, ws->AW + (size_t)q * r, sizeof(double) * r);
            memmove(ws->X + (size_t)a * r, ws->X + (size_t)q * r, sizeof(double) * r);
        }
        ++a;
    }
    if (ws->nL > 0) { /* the leaving rows deleted from the factor, or the factor cut there */
        int k = ws->nL, first = -1, rows = k;
        double rotations = 0.0;
        for (int q = k - 1; q >= 0; --q)
            if (!keep[q]) {
                first = q;
                rotations += 3.0 * (double)(rows - q) * (rows - q);
                --rows;
            }
        if (first >= 0) {
            double again = ((double)k * k * k - (double)first * first * first) / 6.0;
            if (rotations < again) {
                cholesky_keep(ws->L, k, qp->m, keep);
                ws->nL = rows;
            } else {
                ws->nL = first;
            }
        }
    }
    compress_square(ws->S, ws->n, qp->m, keep);
    ws->n = compress_ints(ws->W, ws->n, keep);
}


static int all_reached(const Working *ws, const double *cur, unsigned char *reached) {
    int all = 1;
    for (int q = 0; q < ws->n; ++q) {
        reached[q] = cur[ws->W[q]] <= 1e-12;
        all &= reached[q];
    }
    return all;
}

/* The part of a new to the working set (H^-1 metric): whole - v S^-1 v. */
static double new_part(QP *qp, Working *ws, const double *v, double whole) {
    if (!ws->n) return whole;
    Mark mk = mark(qp->ar);
    int n = ws->n, m = qp->m;
    double *x = take(qp->ar, n), out;
    if (ws_factor(qp, ws)) { /* whole - |L^-1 v|^2 */
        for (int i = 0; i < n; ++i) {
            double t = v[i];
            const double *li = ws->L + (size_t)i * m;
            for (int j = 0; j < i; ++j) t -= li[j] * x[j];
            x[i] = t / li[i];
        }
        out = whole - dot(x, x, n);
    } else {
        solve(qp->ar, ws->S, n, m, v, x);
        out = whole - dot(v, x, n);
    }
    release(qp->ar, mk);
    return out;
}

/* The blocking row i added to ws unless it depends on it (_LevelQP._add). */
static int ws_add(QP *qp, Working *ws, int i, const double *cur) {
    Arena *ar = qp->ar;
    int r = qp->r, m = qp->m, added = 0;
    Mark mk = mark(ar);
    double *v = take(ar, m);
    unsigned char *reached = (unsigned char *)take_ints(ar, m);
    qp_cache(qp, &i, 1);
    const double *a = qp->AP + (size_t)i * r, *ha = qp->HA + (size_t)i * r;
    if (dot(a, a, r) >= SHORT * SHORT) {
        double whole = cached(qp, i, i);
        for (int q = 0; q < ws->n; ++q) v[q] = cached(qp, i, ws->W[q]);
        double fresh = new_part(qp, ws, v, whole);
        if (whole > 0.0 && fresh > DEPENDENT * whole) {
            ws_grow(qp, ws, i, a, ha, v, whole);
            added = 1;
        } else if (!all_reached(ws, cur, reached)) {
            compress_doubles(v, ws->n, reached);
            ws_keep(qp, ws, reached);
            fresh = new_part(qp, ws, v, whole);
            if (whole > 0.0 && fresh > DEPENDENT * whole) {
                ws_grow(qp, ws, i, a, ha, v, whole);
                added = 1;
            }
        }
    } else {
        all_reached(ws, cur, reached);
        ws_keep(qp, ws, reached);
    }
    release(ar, mk);
    return added;
}

/* Row i's squared length in the H^-1 metric and the part of it new to rows W (_schur). */
static void schur(QP *qp, const int *W, int n, int i, double *whole, double *fresh) {
    Arena *ar = qp->ar;
    int r = qp->r;
    Mark mk = mark(ar);
    qp_cache(qp, &i, 1);
    const double *a = qp->AP + (size_t)i * r;
    *whole = *fresh = 0.0;
    if (dot(a, a, r) >= SHORT * SHORT) {
        *whole = *fresh = cached(qp, i, i);
        if (n) {
            double *S = take(ar, (size_t)n * n), *v = take(ar, n), *x = take(ar, n);
            qp_cache(qp, W, n);
            for (int q = 0; q < n; ++q) v[q] = cached(qp, W[q], i);
            gram(qp, W, n, S, n);
            solve(ar, S, n, n, v, x);
            *fresh = *whole - dot(v, x, n);
        }
    }
    release(ar, mk);
}

/* The working set of the seeds independent of the ones before them (_independent). */
static void ws_independent(QP *qp, Working *ws, const int *seeds, int n) {
    Arena *ar = qp->ar;
    int r = qp->r, m = qp->m;
    ws_init(qp, ws, seeds, n);
    if (!n) return;
    Mark mk = mark(ar);
    unsigned char *keep = (unsigned char *)take_ints(ar, m);
    int all = 1;
    for (int q = 0; q < ws->n; ++q) {
        keep[q] = dot(ws->AW + (size_t)q * r, ws->AW + (size_t)q * r, r) >= SHORT * SHORT;
        all &= keep[q];
    }
    if (!all) ws_keep(qp, ws, keep);
    if (ws->n && cholesky_ok(ar, ws->S, ws->n, m, ws->L)) ws->nL = ws->n;
    if (ws->n && ws->nL != ws->n) {
        int *out = take_ints(ar, m), nout = 0;
        for (int q = 0; q < ws->n; ++q) {
            double whole, fresh;
            schur(qp, out, nout, ws->W[q], &whole, &fresh);
            if (whole > 0.0 && fresh > DEPENDENT * whole) out[nout++] = ws->W[q];
        }
        for (int q = 0; q < ws->n; ++q) {
            keep[q] = 0;
            for (int j = 0; j < nout && !keep[q]; ++j) keep[q] = out[j] == ws->W[q];
        }
        ws_keep(qp, ws, keep);
    }
    release(ar, mk);
}

/* The primal active set from y = 0 (_LevelQP._primal); returns whether it hit its cap. */
static int primal(QP *qp, const double *slack, const int *seeds, int nseeds, int cap, double *y,
                  double *cur, int *W_out, int *nW_out, int *changes_out) {
    Arena *ar = qp->ar;
    int r = qp->r, m = qp->m;
    Mark mk = mark(ar);
    double *s0 = take(ar, m), *loose = take(ar, m), *rhs = take(ar, m), *mu = take(ar, m);
    double *res = take(ar, m), *target = take(ar, r), *p = take(ar, r), *Ap = take(ar, m);
    double *shifted = take(ar, m);
    int *added = take_ints(ar, m), *start = take_ints(ar, m);
    unsigned char *inW = (unsigned char *)take_ints(ar, m);
    unsigned char *ignored = (unsigned char *)take_ints(ar, m);
    unsigned char *keep = (unsigned char *)take_ints(ar, m);
    memcpy(s0, slack, sizeof(double) * m);
    memcpy(cur, slack, sizeof(double) * m);
    for (int i = 0; i < r; ++i) y[i] = 0.0;
    Working ws;
    ws_independent(qp, &ws, start, unique(seeds, nseeds, start));
    for (int i = 0; i < m; ++i) {
        inW[i] = ignored[i] = 0;
        added[i] = 0;
        loose[i] = 0.0;
    }
    for (int q = 0; q < ws.n; ++q) inW[ws.W[q]] = 1;
    int changes = 0, hit = 1;
    for (int it = 0; it < cap; ++it) {
        int nW = ws.n;
        if (nW) {
            double big = 0.0, worst = 0.0;
            for (int q = 0; q < nW; ++q) {
                rhs[q] = dot(ws.AW + (size_t)q * r, qp->zu, r) - s0[ws.W[q]];
                if (fabs(s0[ws.W[q]]) > big) big = fabs(s0[ws.W[q]]);
            }
            if (ws_factor(qp, &ws))
                cholesky_solve(ws.S, ws.L, nW, m, rhs, mu);
            else
                solve(ar, ws.S, nW, m, rhs, mu);
            for (int q = 0; q < nW; ++q) {
                res[q] = dot(ws.S + (size_t)q * m, mu, nW) - rhs[q];
                if (fabs(res[q]) > worst) worst = fabs(res[q]);
            }
            if (worst > 1e-9 * (1.0 + big)) { /* round-off made the set dependent */
                int last = ws.W[nW - 1];
                ignored[last] = 1;
                inW[last] = 0;
                for (int q = 0; q < nW; ++q) keep[q] = q < nW - 1;
                ws_keep(qp, &ws, keep);
                ++changes;
                continue;
            }
            memcpy(target, qp->zu, sizeof(double) * r);
            minus_rows(mu, ws.X, NULL, nW, r, target);
        } else {
            memcpy(target, qp->zu, sizeof(double) * r);
        }
        for (int i = 0; i < r; ++i) p[i] = target[i] - y[i];
        double pn = sqrt(dot(p, p, r));
        if (pn > 0.0) {
            ab_times(qp, p, Ap);
            double tau = 1.0, best = INFINITY;
            int block = -1, j = -1;
            for (int i = 0; i < m; ++i) {
                if (!(Ap[i] > BLOCK * pn) || inW[i] || ignored[i]) continue;
                double ratio = (cur[i] > 0.0 ? cur[i] : 0.0) / Ap[i];
                if (j < 0 || ratio < best) {
                    best = ratio;
                    j = i;
                }
            }
            if (j >= 0 && best < 1.0) {
                tau = best;
                block = j;
            }
            axpy(tau, p, y, r);
            axpy(-tau, Ap, cur, m);
            if (block >= 0) {
                for (int i = 0; i < m; ++i) shifted[i] = cur[i] - loose[i];
                int ok = ws_add(qp, &ws, block, shifted);
                for (int i = 0; i < m; ++i) inW[i] = 0;
                for (int q = 0; q < ws.n; ++q) inW[ws.W[q]] = 1;
                if (ok) {
                    added[block] += 1;
                    if (added[block] > 1) { /* anti-cycling: a row added again is relaxed */
                        s0[block] += RELAX * added[block];
                        cur[block] += RELAX * added[block];
                        loose[block] += RELAX * added[block];
                    }
                    ++changes;
                } else {
                    ignored[block] = 1;
                }
                continue;
            }
        }
        int least = 0;
        double big = 0.0;
        for (int q = 0; q < nW; ++q) {
            if (mu[q] < mu[least]) least = q;
            if (fabs(mu[q]) > big) big = fabs(mu[q]);
        }
        if (!nW || mu[least] >= -1e-12 * (big > 1.0 ? big : 1.0)) {
            hit = 0;
            break;
        }
        for (int q = 0; q < nW; ++q) keep[q] = q != least;
        ws_keep(qp, &ws, keep);
        for (int i = 0; i < m; ++i) {
            inW[i] = 0;
            ignored[i] = 0;
        }
        for (int q = 0; q < ws.n; ++q) inW[ws.W[q]] = 1;
        ++changes;
    }
    memcpy(W_out, ws.W, sizeof(int) * ws.n);
    *nW_out = ws.n;
    *changes_out = changes;
    release(ar, mk);
    return hit;
}

/* The largest violation max(AB y - slack, 0). */
static double excess(const QP *qp, const double *y, const double *slack, double *moved) {
    ab_times(qp, y, moved);
    double worst = 0.0;
    for (int i = 0; i < qp->m; ++i)
        if (moved[i] - slack[i] > worst) worst = moved[i] - slack[i];
    return worst;
}

typedef struct {
    int nW, changes, hit, tried;
    int *W;      /* capacity m */
    double *y;   /* r */
    double *left; /* m: the slack at y */
} Answer;

/* The answer of one try: its point, slack, working set and counts copied into out. */
static void take_answer(Answer *out, int r, int m, const double *y, const double *left,
                        const int *W, int nW, int changes, int hit) {
    memcpy(out->y, y, sizeof(double) * r);
    memcpy(out->left, left, sizeof(double) * m);
    memcpy(out->W, W, sizeof(int) * nW);
    out->nW = nW;
    out->changes = changes;
    out->hit = hit;
}

/* From y = 0 to the level's KKT point (_LevelQP.solve). */
static void qp_solve(QP *qp, const double *slack, const int *seeds, int nseeds, int cap,
                     int use_predictor, Answer *out) {
    Arena *ar = qp->ar;
    int r = qp->r, m = qp->m;
    Mark mk = mark(ar);
    out->tried = 0;
    if (!use_predictor) {
        out->hit = primal(qp, slack, seeds, nseeds, cap, out->y, out->left, out->W, &out->nW,
                          &out->changes);
        release(ar, mk);
        return;
    }
    Prediction first, again;
    Prediction *runs[2] = {&first, &again};
    for (int k = 0; k < 2; ++k) {
        runs[k]->W = take_ints(ar, m);
        runs[k]->best = take_ints(ar, m);
        runs[k]->dual = take_ints(ar, m);
        runs[k]->y = out->y;
        runs[k]->left = out->left;
    }
    predict(qp, slack, seeds, nseeds, ADDS, &first);
    Prediction *last = &first;
    int tried = first.iterations;
    int *dual_W = first.dual, ndual = first.ndual, *best = first.best, nbest = first.nbest;
    if (!first.found) { /* once more from its best set, one row joining at a time */
        predict(qp, slack, first.best, first.nbest, 1, &again);
        tried += again.iterations;
        if (again.ndual) {
            dual_W = again.dual;
            ndual = again.ndual;
        }
        best = again.best;
        nbest = again.nbest;
        last = &again;
    }
    out->tried = tried;
    if (last->found) {
        memcpy(out->W, last->W, sizeof(int) * last->nW);
        out->nW = last->nW;
        out->changes = 0;
        out->hit = 0;
        release(ar, mk);
        return;
    }
    int *Wd = take_ints(ar, m), nd = ndual, count = 0;
    double *yd = take(ar, r), *moved = take(ar, m), *leftd = take(ar, m);
    memcpy(Wd, dual_W, sizeof(int) * ndual);
    int done = dual(qp, slack, Wd, &nd, cap, yd, &count);
    ab_times(qp, yd, moved);
    double past = 0.0;
    for (int i = 0; i < m; ++i) {
        leftd[i] = slack[i] - moved[i];
        if (-leftd[i] > past) past = -leftd[i];
        if (leftd[i] < 0.0) leftd[i] = 0.0;
    }
    if (done && past <= ILL) {
        memcpy(out->y, yd, sizeof(double) * r);
        memcpy(out->left, leftd, sizeof(double) * m);
        memcpy(out->W, Wd, sizeof(int) * nd);
        out->nW = nd;
        out->changes = count;
        out->hit = 0;
        release(ar, mk);
        return;
    }
    /* the primal method from its best set, the seeds, none; the least violating kept */
    const int *starts[3] = {best, seeds, NULL};
    int nstarts[3] = {nbest, nseeds, 0};
    double overs[4];
    double *ys[4], *lefts[4];
    int *Ws[4], nWs[4], changes[4], hits[4];
    for (int k = 0; k < 3; ++k) {
        ys[k] = take(ar, r);
        lefts[k] = take(ar, m);
        Ws[k] = take_ints(ar, m);
        hits[k] = primal(qp, slack, starts[k], nstarts[k], cap, ys[k], lefts[k], Ws[k], &nWs[k],
                         &changes[k]);
        overs[k] = excess(qp, ys[k], slack, moved);
        if (!hits[k] && overs[k] <= CROSSED) {
            take_answer(out, r, m, ys[k], lefts[k], Ws[k], nWs[k], changes[k], hits[k]);
            release(ar, mk);
            return;
        }
    }
    overs[3] = past;
    ys[3] = yd;
    lefts[3] = leftd;
    Ws[3] = Wd;
    nWs[3] = nd;
    changes[3] = count;
    hits[3] = 0;
    int k = 0;
    for (int j = 1; j < 4; ++j)
        if (overs[j] < overs[k]) k = j;
    take_answer(out, r, m, ys[k], lefts[k], Ws[k], nWs[k], changes[k], hits[k]);
    if (overs[k] > CROSSED) { /* still past a row: cut back to it (from y = 0, feasible) */
        ab_times(qp, out->y, moved);
        double t = 1.0;
        for (int i = 0; i < m; ++i)
            if (moved[i] > slack[i]) {
                double ratio = (slack[i] > 0.0 ? slack[i] : 0.0) / moved[i];
                if (ratio < t) t = ratio;
            }
        for (int i = 0; i < r; ++i) out->y[i] *= t;
        ab_times(qp, out->y, moved);
        for (int i = 0; i < m; ++i) {
            double left = slack[i] - moved[i];
            out->left[i] = left > 0.0 ? left : 0.0;
        }
        out->hit = 1;
    }
    release(ar, mk);
}

/* The damped model of min |M y - residual|^2 + lam^2 |y|^2 (_damped_model, damped_qp): zu,
 * the rank, V_r (rank x r) and c.  band: NaN for none. */
static int damped_model(Arena *ar, const double *M, int k, int r, const double *residual,
                        double lam, double floor_, double rank_tol, double band, double *zu,
                        double *Vr, double *c, double *null_out) {
    Mark mk = mark(ar);
    double *U = take(ar, (size_t)k * k), *s = take(ar, k), *Vt = take(ar, (size_t)k * r);
    if (k) svd_wide(ar, M, k, r, U, s, Vt);
    int top = k < r ? k : r, rank = 0;
    while (rank < top && s[rank] > rank_tol) ++rank;
    double null_ = (lam > floor_ ? lam : floor_);
    null_ *= null_;
    for (int i = 0; i < r; ++i) zu[i] = 0.0;
    for (int q = 0; q < rank; ++q) {
        double sr = s[q], mu = lam * lam;
        if (!isnan(band)) {
            double f = 1.0 - (sr / band) * (sr / band);
            mu = lam * lam * (f > 0.0 ? f : 0.0);
        }
        double sq = sr * sr + mu;
        c[q] = 1.0 / null_ - 1.0 / sq;
        double proj = 0.0;
        for (int i = 0; i < k; ++i) proj += U[(size_t)i * k + q] * residual[i];
        memcpy(Vr + (size_t)q * r, Vt + (size_t)q * r, sizeof(double) * r);
        axpy(sr / sq * proj, Vr + (size_t)q * r, zu, r);
    }
    *null_out = null_;
    release(ar, mk);
    return rank;
}

static void qp_setup(QP *qp, Arena *ar, int r, int m, const double *AB, const Sparse *ABs,
                     const double *Q, int nq, double *AP, double *HA, double *azu,
                     double *pu, double *pw, unsigned char *known, unsigned char *shrt,
                     double *tq, int *slot, int *order, double *G) {
    memset(qp, 0, sizeof(*qp));
    qp->ar = ar;
    qp->r = r;
    qp->m = m;
    qp->AB = AB;
    qp->ABs = ABs;
    qp->Q = Q;
    qp->nq = nq;
    qp->AP = AP;
    qp->HA = HA;
    qp->azu = azu;
    qp->pu = pu;
    qp->pw = pw;
    /* (by the pins where that costs less than half the r products: AB's nonzeros read
     * scattered, so counted twice; a box row of the uncoupled spines has one) */
    qp->by_pins = 4.0 * ABs->start[m] / (m > 0 ? m : 1) + 2.0 * nq < r;
    qp->known = known;
    qp->shrt = shrt;
    qp->tq = tq;
    qp->slot = slot;
    qp->order = order;
    qp->G = G;
    qp->nc = 0;
    memset(known, 0, m);
    memset(shrt, 0, m);
}

static int exact_step(Arena *ar, int nl, const int *level_rows, int n, int r, int m, int user,
                      const double *jac, const double *target, const double *basis,
                      const double *dq0, const double *damping, const double *bands,
                      const double *A, const double *AB, const double *b,
                      const double *joint_space, double rank_tol, int cap, int use_predictor,
                      const int *seed_counts, const int *seeds, double *dq, double *partial,
                      int *ranks, int *working_counts, int *working, int *stats,
                      int *recovered, int *active, const double *work_start, int reuse) {
    if (nl < 0 || n < 0 || r < 0 || m < 0 || user < 0 || user > m) return CS_BAD_SIZE;
    if (cap < 0) cap = 4 * r + 20;
    if (seed_counts) {
        int total = 0;
        for (int k = 0; k < nl; ++k) {
            if (seed_counts[k] < 0) return CS_BAD_SIZE;
            total += seed_counts[k];
        }
        for (int q = 0; q < total; ++q)
            if (seeds[q] < 0 || seeds[q] >= m) return CS_BAD_SIZE;
    }
    int rows_max = 0;
    for (int k = 0; k < nl; ++k) {
        if (level_rows[k] < 0) return CS_BAD_SIZE;
        if (level_rows[k] > rows_max) rows_max = level_rows[k];
    }
    /* The constants' nonzeros first, at the head of the caller's workspace: kept there from
     * one call to the next while the caller says they are the same (header: a mark, the
     * sizes, the nonzero counts). */
    double *header = take(ar, 8);
    int kept = reuse && header[0] == 20261224.0 && header[1] == n && header[2] == r &&
               header[3] == m;
    Sparse ABs, Bs, As;
    sparse_of(ar, AB, m, r, &ABs, kept ? (long)header[4] : -1);
    sparse_of(ar, basis, n, r, &Bs, kept ? (long)header[5] : -1);
    sparse_of(ar, A, m, n, &As, kept ? (long)header[6] : -1);
    if (kept) {
        ABs.mirror = (int)header[7];
    } else {
        sparse_mirror(&ABs, (m - user) / 2);
    }
    header[0] = 0.0;
    if (work_start && ar->top && ar->top->data == work_start) { /* all in the workspace */
        header[0] = 20261224.0;
        header[1] = n;
        header[2] = r;
        header[3] = m;
        header[4] = ABs.start[m];
        header[5] = Bs.start[n];
        header[6] = As.start[m];
        header[7] = ABs.mirror;
    }
    double *truth = take(ar, m), *z = take(ar, r), *slack = take(ar, m), *Q = take(ar, (size_t)r * r);
    double *AP = take(ar, (size_t)m * r), *HA = take(ar, (size_t)m * r), *tq = take(ar, r + 1);
    double *azu = take(ar, m), *pu = take(ar, (size_t)m * r), *pw = take(ar, (size_t)m * r);
    unsigned char *known = (unsigned char *)take_ints(ar, m);
    unsigned char *shrt = (unsigned char *)take_ints(ar, m);
    int *slot = take_ints(ar, m), *order = take_ints(ar, m);
    double *G = take(ar, (size_t)m * m);
    double *Jz = take(ar, (size_t)rows_max * r), *M = take(ar, (size_t)rows_max * r);
    double *res = take(ar, rows_max + 1), *zu = take(ar, r), *Vr = take(ar, (size_t)rows_max * r);
    double *c = take(ar, rows_max + 1), *moved = take(ar, m), *JQ = take(ar, (size_t)rows_max * r);
    int *carry = take_ints(ar, m), ncarry = 0, nq = 0, nrec = 0;
    int changes = 0, capped = 0, predicted = 0;
    Answer ans;
    ans.W = take_ints(ar, m);
    ans.y = take(ar, r);
    ans.left = take(ar, m);
    sparse_times(&As, dq0, truth);
    for (int i = 0; i < m; ++i) truth[i] = b[i] - truth[i];
    for (int i = 0; i < r; ++i) z[i] = 0.0;
    int past = 0;
    for (int i = 0; i < m; ++i) past |= truth[i] < -RECOVER;
    QP qp;
    if (past) {
        int *bad = take_ints(ar, m);
        double *Mb = take(ar, (size_t)m * r), *rb = take(ar, m), *Vb = take(ar, (size_t)m * r);
        double *cb = take(ar, m);
        for (int g = 0; g < 2; ++g) {
            int lo = g ? user : 0, hi = g ? m : user, nbad = 0;
            for (int i = lo; i < hi; ++i)
                if (truth[i] < -RECOVER) bad[nbad++] = i;
            if (!nbad) continue;
            for (int q = 0; q < nbad; ++q) {
                recovered[nrec++] = bad[q];
                memcpy(Mb + (size_t)q * r, AB + (size_t)bad[q] * r, sizeof(double) * r);
                rb[q] = truth[bad[q]];
            }
            qp_setup(&qp, ar, r, m, AB, &ABs, Q, 0, AP, HA, azu, pu, pw, known, shrt, tq, slot, order, G);
            qp.rank = damped_model(ar, Mb, nbad, r, rb, 0.0, FLOOR, rank_tol, NAN, zu, Vb, cb,
                                   &qp.null_);
            qp.zu = zu;
            qp.Vr = Vb;
            qp.c = cb;
            for (int i = 0; i < m; ++i) slack[i] = truth[i] > 0.0 ? truth[i] : 0.0;
            qp_solve(&qp, slack, carry, ncarry, cap, use_predictor, &ans);
            axpy(1.0, ans.y, z, r);
            ab_times(&qp, ans.y, moved);
            for (int i = 0; i < m; ++i) truth[i] -= moved[i];
            for (int q = 0; q < nbad; ++q)
                if (truth[bad[q]] < 0.0) truth[bad[q]] = 0.0;
            changes += ans.changes;
            capped |= ans.hit;
            predicted += ans.tried;
            memcpy(carry, ans.W, sizeof(int) * ans.nW);
            ncarry = ans.nW;
        }
    }
    for (int i = 0; i < m; ++i) slack[i] = truth[i] > 0.0 ? truth[i] : 0.0;
    int offset = 0, seed_offset = 0, wout = 0;
    for (int k = 0; k < nl; ++k) {
        int mk_rows = level_rows[k];
        const double *J = jac + (size_t)offset * n;
        double scale = 0.0;
        for (int i = 0; i < mk_rows; ++i) {
            const double *row = J + (size_t)i * n;
            double *jz = Jz + (size_t)i * r;
            scale += dot(row, row, n);
            for (int j = 0; j < r; ++j) jz[j] = 0.0;
            for (int d = 0; d < n; ++d)
                if (row[d] != 0.0) sparse_row_axpy(&Bs, d, row[d], jz);
            res[i] = target[offset + i] - dot(row, dq0, n) - dot(jz, z, r);
        }
        scale = mk_rows ? sqrt(scale / mk_rows) : 0.0;
        memcpy(M, Jz, sizeof(double) * mk_rows * r);
        if (nq) { /* M = Jz P = Jz - (Jz Q^T) Q */
            for (int i = 0; i < mk_rows; ++i)
                for (int q = 0; q < nq; ++q)
                    JQ[(size_t)i * nq + q] = dot(Jz + (size_t)i * r, Q + (size_t)q * r, r);
            for (int i = 0; i < mk_rows; ++i)
                for (int q = 0; q < nq; ++q)
                    axpy(-JQ[(size_t)i * nq + q], Q + (size_t)q * r, M + (size_t)i * r, r);
        }
        double floor_ = FLOOR * scale > 1e-9 ? FLOOR * scale : 1e-9;
        qp_setup(&qp, ar, r, m, AB, &ABs, Q, nq, AP, HA, azu, pu, pw, known, shrt, tq, slot, order, G);
        int rank = damped_model(ar, M, mk_rows, r, res, damping[k], floor_, rank_tol,
                                bands ? bands[k] : NAN, zu, Vr, c, &qp.null_);
        qp.rank = rank;
        qp.zu = zu;
        qp.Vr = Vr;
        qp.c = c;
        const int *seed = seeds + seed_offset;
        int nseed = seed_counts ? seed_counts[k] : 0;
        seed_offset += nseed;
        if (nseed)
            qp_solve(&qp, slack, seed, nseed, cap, use_predictor, &ans);
        else
            qp_solve(&qp, slack, carry, ncarry, cap, use_predictor, &ans);
        axpy(1.0, ans.y, z, r);
        memcpy(slack, ans.left, sizeof(double) * m);
        changes += ans.changes;
        capped |= ans.hit;
        predicted += ans.tried;
        memcpy(carry, ans.W, sizeof(int) * ans.nW);
        ncarry = ans.nW;
        working_counts[k] = ans.nW;
        memcpy(working + wout, ans.W, sizeof(int) * ans.nW);
        wout += ans.nW;
        ranks[k] = rank;
        double *part = partial + (size_t)k * n;
        sparse_times(&Bs, z, part);
        for (int d = 0; d < n; ++d) part[d] += dq0[d];
        if (rank && (k + 1 < nl || joint_space)) {
            if (nq + rank > r) rank = r - nq; /* (round-off only: the pins span at most r) */
            memcpy(Q + (size_t)nq * r, Vr, sizeof(double) * rank * r);
            nq += rank;
        }
        offset += mk_rows;
    }
    if (joint_space) {
        double *g = take(ar, r);
        for (int j = 0; j < r; ++j) g[j] = 0.0;
        for (int d = 0; d < n; ++d)
            if (joint_space[d] != 0.0) sparse_row_axpy(&Bs, d, joint_space[d], g);
        qp_setup(&qp, ar, r, m, AB, &ABs, Q, nq, AP, HA, azu, pu, pw, known, shrt, tq, slot, order, G);
        project(&qp, g);
        qp.zu = g;
        qp.identity = 1;
        qp_solve(&qp, slack, carry, ncarry, cap, use_predictor, &ans);
        axpy(1.0, ans.y, z, r);
        memcpy(slack, ans.left, sizeof(double) * m);
        changes += ans.changes;
        capped |= ans.hit;
        predicted += ans.tried;
    }
    int nactive = 0;
    for (int i = 0; i < m; ++i)
        if (slack[i] <= 1e-10) active[nactive++] = i;
    sparse_times(&Bs, z, dq);
    for (int d = 0; d < n; ++d) dq[d] += dq0[d];
    stats[0] = changes;
    stats[1] = capped;
    stats[2] = predicted;
    stats[3] = nrec;
    stats[4] = nactive;
    return CS_OK;
}

/* cs_exact_step's arguments, so that only a pointer lives across setjmp. */
typedef struct {
    int nl, n, r, m, user, cap, predict, reuse;
    const int *level_rows, *seed_counts, *seeds;
    const double *jac, *target, *basis, *dq0, *damping, *bands, *A, *AB, *b, *joint_space;
    const double *work;
    double rank_tol;
    double *dq, *partial;
    int *ranks, *working_counts, *working, *stats, *recovered, *active;
} StepCall;

static int guarded(Arena *ar, const StepCall *c) {
    if (setjmp(ar->fail)) return CS_NO_MEMORY; /* scratch memory refused */
    return exact_step(ar, c->nl, c->level_rows, c->n, c->r, c->m, c->user, c->jac, c->target,
                      c->basis, c->dq0, c->damping, c->bands, c->A, c->AB, c->b, c->joint_space,
                      c->rank_tol, c->cap, c->predict, c->seed_counts, c->seeds, c->dq,
                      c->partial, c->ranks, c->working_counts, c->working, c->stats,
                      c->recovered, c->active, c->work, c->reuse);
}

CS_EXPORT int cs_exact_step(int nl, const int *level_rows, int n, int r, int m, int user,
                            const double *jac, const double *target, const double *basis,
                            const double *dq0, const double *damping, const double *bands,
                            const double *A, const double *AB, const double *b,
                            const double *joint_space, double rank_tol, int cap, int predict,
                            const int *seed_counts, const int *seeds, double *dq,
                            double *partial, int *ranks, int *working_counts, int *working,
                            int *stats, int *recovered, int *active, double *work,
                            int work_size, int reuse) {
    int given_work = work && work_size > 0;
    StepCall call = {nl, n, r, m, user, cap, predict, reuse, level_rows, seed_counts, seeds,
                     jac, target, basis, dq0, damping, bands, A, AB, b, joint_space,
                     given_work ? work : NULL, rank_tol, dq, partial, ranks, working_counts,
                     working, stats, recovered, active};
    Arena ar;
    Chunk given = {NULL, given_work ? (size_t)work_size : 0, 0, 0, work};
    ar.top = given_work ? &given : NULL;
    int code = guarded(&ar, &call);
    release(&ar, (Mark){given_work ? &given : NULL, 0});
    return code;
}
