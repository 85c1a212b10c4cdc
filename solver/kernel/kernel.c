/* The solver's compiled kernel (see kernel.h for the ABI and the packed layouts). */
#include "kernel.h"

#include <math.h>
#include <stdint.h>
#include <string.h>

#define SMALL_ANGLE 1e-4 /* below this angle, Taylor series replace the closed forms */

typedef struct {
    int nj, nd;
    const int *parents, *dof_joint, *dof_linear;
    const double *offsets, *rests, *basis, *masses, *coms;
} Model;

typedef struct {
    double *rotations, *positions, *axes, *subtrees, *com;
} Frames;

static int unpack(const int *ints, const double *doubles, Model *m) {
    m->nj = ints[0];
    m->nd = ints[1];
    if (m->nj < 0 || m->nd < 0) return CS_BAD_SIZE;
    m->parents = ints + 2;
    m->dof_joint = m->parents + m->nj;
    m->dof_linear = m->dof_joint + m->nd;
    m->offsets = doubles;
    m->rests = m->offsets + 3 * m->nj;
    m->basis = m->rests + 9 * m->nj;
    m->masses = m->basis + 3 * m->nd;
    m->coms = m->masses + m->nj;
    for (int j = 0; j < m->nj; ++j)
        if (m->parents[j] >= j || m->parents[j] < -1) return CS_BAD_SIZE;
    for (int k = 0; k < m->nd; ++k)
        if (m->dof_joint[k] < 0 || m->dof_joint[k] >= m->nj ||
            (k && m->dof_joint[k] < m->dof_joint[k - 1]))
            return CS_BAD_SIZE;
    return CS_OK;
}

static Frames frames(const Model *m, double *kin) {
    Frames f;
    f.rotations = kin;
    f.positions = f.rotations + 9 * m->nj;
    f.axes = f.positions + 3 * m->nj;
    f.subtrees = f.axes + 3 * m->nd;
    f.com = f.subtrees + 4 * m->nj;
    return f;
}

/* c = a b for row-major 3x3 matrices (c distinct from a and b). */
static void mat_mul(const double *a, const double *b, double *c) {
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
            c[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
}

/* y = a x for a row-major 3x3 matrix. */
static void mat_vec(const double *a, const double *x, double *y) {
    for (int i = 0; i < 3; ++i) y[i] = a[3 * i] * x[0] + a[3 * i + 1] * x[1] + a[3 * i + 2] * x[2];
}

static void cross(const double *a, const double *b, double *c) {
    c[0] = a[1] * b[2] - a[2] * b[1];
    c[1] = a[2] * b[0] - a[0] * b[2];
    c[2] = a[0] * b[1] - a[1] * b[0];
}

/* The exponential map exp([v]x) and its right Jacobian I - b [v]x + c [v]x^2, with
 * a = sin t / t, b = (1 - cos t) / t^2, c = (t - sin t) / t^3 (series near zero). */
static void exp_and_right(const double *v, double *motion, double *right) {
    double t2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    double t = sqrt(t2), a, b, c;
    if (t < SMALL_ANGLE) {
        a = 1.0 - t2 / 6.0;
        b = 0.5 - t2 / 24.0;
        c = 1.0 / 6.0 - t2 / 120.0;
    } else {
        double s = sin(t), inv = 1.0 / t, inv2 = inv * inv;
        a = s * inv;
        b = (1.0 - cos(t)) * inv2;
        c = (t - s) * inv2 * inv;
    }
    double K[9] = {0.0, -v[2], v[1], v[2], 0.0, -v[0], -v[1], v[0], 0.0};
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
            double K2 = v[i] * v[j] - (i == j ? t2 : 0.0);
            double eye = i == j ? 1.0 : 0.0;
            motion[3 * i + j] = eye + a * K[3 * i + j] + b * K2;
            right[3 * i + j] = eye - b * K[3 * i + j] + c * K2;
        }
}

CS_EXPORT int cs_abi_version(void) { return CS_ABI_VERSION; }

/* Joint j's motion at q (its dofs from *k on, *k left after them): the rotation exp(v) and
 * its right Jacobian, the local rotation rest exp(v) and the local offset offset + rest t. */
static void joint_motion(const Model *m, int j, const double *q, int *k, double *motion,
                         double *right, double *local, double *offset) {
    double v[3] = {0.0, 0.0, 0.0}, t[3] = {0.0, 0.0, 0.0}, moved[3];
    for (; *k < m->nd && m->dof_joint[*k] == j; ++*k) {
        double *into = m->dof_linear[*k] ? t : v;
        for (int i = 0; i < 3; ++i) into[i] += m->basis[3 * *k + i] * q[*k];
    }
    exp_and_right(v, motion, right);
    const double *rest = m->rests + 9 * j;
    mat_mul(rest, motion, local);
    mat_vec(rest, t, moved);
    for (int i = 0; i < 3; ++i) offset[i] = m->offsets[3 * j + i] + moved[i];
}

/* Joint j's world frame R, p from its local one and its parent's (already in R, p). */
static void compose(const Model *m, int j, const double *local, const double *offset,
                    double *rotations, double *positions) {
    double *R = rotations + 9 * j, *p = positions + 3 * j;
    int parent = m->parents[j];
    if (parent < 0) {
        memcpy(R, local, sizeof(double) * 9);
        memcpy(p, offset, sizeof(double) * 3);
        return;
    }
    const double *Rp = rotations + 9 * parent, *pp = positions + 3 * parent;
    double turned[3];
    mat_mul(Rp, local, R);
    mat_vec(Rp, offset, turned);
    for (int i = 0; i < 3; ++i) p[i] = pp[i] + turned[i];
}

CS_EXPORT int cs_forward(const int *ints, const double *doubles, const double *q, double *kin) {
    Model m;
    int status = unpack(ints, doubles, &m);
    if (status != CS_OK) return status;
    Frames f = frames(&m, kin);
    int k = 0;
    for (int j = 0; j < m.nj; ++j) {
        int first = k;
        double motion[9], right[9], local[9], offset[3];
        joint_motion(&m, j, q, &k, motion, right, local, offset);
        compose(&m, j, local, offset, f.rotations, f.positions);
        const double *R = f.rotations + 9 * j;
        /* A rotational dof turns about R Jr(v) basis (R exp(v)^T times the left Jacobian); a
         * translation moves along the frame before the motion, R exp(v)^T basis. */
        double Rright[9], before[9];
        mat_mul(R, right, Rright);
        for (int i = 0; i < 3; ++i)
            for (int c = 0; c < 3; ++c)
                before[3 * i + c] = R[3 * i] * motion[3 * c] + R[3 * i + 1] * motion[3 * c + 1] +
                                    R[3 * i + 2] * motion[3 * c + 2];
        for (int d = first; d < k; ++d)
            mat_vec(m.dof_linear[d] ? before : Rright, m.basis + 3 * d, f.axes + 3 * d);
    }
    if (k != m.nd) return CS_BAD_SIZE;
    /* Subtree sums of mass-weighted segment centres, children before parents. */
    for (int j = 0; j < m.nj; ++j) {
        double centre[3], *s = f.subtrees + 4 * j;
        mat_vec(f.rotations + 9 * j, m.coms + 3 * j, centre);
        for (int i = 0; i < 3; ++i) s[i] = m.masses[j] * (f.positions[3 * j + i] + centre[i]);
        s[3] = m.masses[j];
    }
    double total[4] = {0.0, 0.0, 0.0, 0.0};
    for (int j = 0; j < m.nj; ++j)
        for (int i = 0; i < 4; ++i) total[i] += f.subtrees[4 * j + i];
    for (int j = m.nj - 1; j >= 0; --j) {
        int parent = m.parents[j];
        if (parent >= 0)
            for (int i = 0; i < 4; ++i) f.subtrees[4 * parent + i] += f.subtrees[4 * j + i];
    }
    for (int i = 0; i < 3; ++i) f.com[i] = total[3] > 0.0 ? total[i] / total[3] : 0.0;
    f.com[3] = total[3];
    return CS_OK;
}

CS_EXPORT int cs_world_frames(const int *ints, const double *doubles, int b, const double *qs,
                              double *rotations, double *positions) {
    Model m;
    int status = unpack(ints, doubles, &m);
    if (status != CS_OK) return status;
    if (b < 0) return CS_BAD_SIZE;
    for (int pose = 0; pose < b; ++pose) {
        const double *q = qs + (size_t)m.nd * pose;
        double *R = rotations + (size_t)9 * m.nj * pose, *p = positions + (size_t)3 * m.nj * pose;
        int k = 0;
        for (int j = 0; j < m.nj; ++j) {
            double motion[9], right[9], local[9], offset[3];
            joint_motion(&m, j, q, &k, motion, right, local, offset);
            compose(&m, j, local, offset, R, p);
        }
        if (k != m.nd) return CS_BAD_SIZE;
    }
    return CS_OK;
}

/* Is joint a the joint j or one of its ancestors? */
static int is_ancestor(const Model *m, int a, int j) {
    while (j > a) j = m->parents[j];
    return j == a;
}

/* Columns of a point x on joint j: axis x (x - origin) for a rotational dof moving j, the
 * axis for a linear one, zero for the others; into rows[3*nd]. */
static void point_columns(const Model *m, const Frames *f, int j, const double *x,
                          double *rows) {
    memset(rows, 0, sizeof(double) * 3 * m->nd);
    for (int k = 0; k < m->nd; ++k) {
        int owner = m->dof_joint[k];
        if (!is_ancestor(m, owner, j)) continue;
        const double *axis = f->axes + 3 * k;
        double column[3];
        if (m->dof_linear[k]) {
            memcpy(column, axis, sizeof column);
        } else {
            const double *origin = f->positions + 3 * owner;
            double lever[3] = {x[0] - origin[0], x[1] - origin[1], x[2] - origin[2]};
            cross(axis, lever, column);
        }
        for (int i = 0; i < 3; ++i) rows[i * m->nd + k] = column[i];
    }
}

CS_EXPORT int cs_point_jacobians(const int *ints, const double *doubles, const double *kin,
                                 int k, const int *joints, const double *locals, double *x,
                                 double *jac) {
    Model m;
    int status = unpack(ints, doubles, &m);
    if (status != CS_OK) return status;
    Frames f = frames(&m, (double *)kin);
    for (int i = 0; i < k; ++i) {
        int j = joints[i];
        if (j < 0 || j >= m.nj) return CS_BAD_SIZE;
        double turned[3];
        mat_vec(f.rotations + 9 * j, locals + 3 * i, turned);
        for (int c = 0; c < 3; ++c) x[3 * i + c] = f.positions[3 * j + c] + turned[c];
        point_columns(&m, &f, j, x + 3 * i, jac + (size_t)3 * m.nd * i);
    }
    return CS_OK;
}

/* Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd). */
static void matrix_to_quaternion(const double *R, double *q) {
    double trace = R[0] + R[4] + R[8];
    double diagonal[4] = {trace, R[0], R[4], R[8]};
    int best = 0;
    for (int i = 1; i < 4; ++i)
        if (diagonal[i] > diagonal[best]) best = i;
    double s;
    if (best == 0) {
        s = 2.0 * sqrt(fmax(1.0 + trace, 0.0));
        q[0] = 0.25 * s;
        q[1] = (R[7] - R[5]) / s;
        q[2] = (R[2] - R[6]) / s;
        q[3] = (R[3] - R[1]) / s;
    } else if (best == 1) {
        s = 2.0 * sqrt(fmax(1.0 + R[0] - R[4] - R[8], 0.0));
        q[0] = (R[7] - R[5]) / s;
        q[1] = 0.25 * s;
        q[2] = (R[1] + R[3]) / s;
        q[3] = (R[2] + R[6]) / s;
    } else if (best == 2) {
        s = 2.0 * sqrt(fmax(1.0 - R[0] + R[4] - R[8], 0.0));
        q[0] = (R[2] - R[6]) / s;
        q[1] = (R[1] + R[3]) / s;
        q[2] = 0.25 * s;
        q[3] = (R[5] + R[7]) / s;
    } else {
        s = 2.0 * sqrt(fmax(1.0 - R[0] - R[4] + R[8], 0.0));
        q[0] = (R[3] - R[1]) / s;
        q[1] = (R[2] + R[6]) / s;
        q[2] = (R[5] + R[7]) / s;
        q[3] = 0.25 * s;
    }
    double n = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    double sign = q[0] < 0.0 ? -1.0 : 1.0;
    for (int i = 0; i < 4; ++i) q[i] *= sign / n;
}

/* Rotation vector of a rotation matrix, angle in [0, pi] (the branches of log_map). */
static void log_map(const double *R, double *v) {
    double wx = R[7] - R[5], wy = R[2] - R[6], wz = R[3] - R[1]; /* 2 sin(t) axis */
    double cos2 = R[0] + R[4] + R[8] - 1.0;                       /* 2 cos(t) */
    if (cos2 > -1.0) {
        double sin2 = sqrt(wx * wx + wy * wy + wz * wz);
        double theta = atan2(sin2, cos2);
        double f = sin2 < 1e-6 ? 0.5 * (1.0 + theta * theta / 6.0) : theta / sin2;
        v[0] = f * wx;
        v[1] = f * wy;
        v[2] = f * wz;
        return;
    }
    double q[4];
    matrix_to_quaternion(R, q);
    double s = sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    double f = s < 1e-12 ? 2.0 : 2.0 * atan2(s, q[0]) / s;
    for (int i = 0; i < 3; ++i) v[i] = f * q[i + 1];
}

CS_EXPORT int cs_tasks(const int *ints, const double *doubles, const double *kin, int nt,
                       const int *spec_ints, const double *spec_doubles, int rows, double *err,
                       double *jac) {
    Model m;
    int status = unpack(ints, doubles, &m);
    if (status != CS_OK) return status;
    Frames f = frames(&m, (double *)kin);
    int nd = m.nd, row = 0;
    double scratch_error[3];
    for (int t = 0; t < nt; ++t) {
        const int *spec = spec_ints + CS_TASK_INTS * t;
        const double *data = spec_doubles + CS_TASK_DOUBLES * t;
        int kind = spec[0], j = spec[1], n = spec[2];
        if (n < 1 || n > 3 || row + n > rows) return CS_BAD_SIZE;
        for (int r = 0; r < n; ++r)
            if (spec[3 + r] < 0 || spec[3 + r] > 2) return CS_BAD_SIZE;
        if (kind != CS_COM && (j < 0 || j >= m.nj || n != 3)) return CS_BAD_SIZE;
        double *e = err + row, *J = jac + (size_t)row * nd;
        memset(J, 0, sizeof(double) * n * nd);
        if (kind == CS_POSITION) {
            double x[3], turned[3];
            mat_vec(f.rotations + 9 * j, data + 9, turned);
            for (int i = 0; i < 3; ++i) x[i] = f.positions[3 * j + i] + turned[i];
            for (int i = 0; i < 3; ++i) e[i] = data[i] - x[i];
            point_columns(&m, &f, j, x, J);
        } else if (kind == CS_ORIENTATION) {
            const double *R = f.rotations + 9 * j;
            double offset[9];
            for (int a = 0; a < 3; ++a) /* goal R^T */
                for (int b = 0; b < 3; ++b)
                    offset[3 * a + b] = data[3 * a] * R[3 * b] + data[3 * a + 1] * R[3 * b + 1] +
                                        data[3 * a + 2] * R[3 * b + 2];
            log_map(offset, e);
            for (int k = 0; k < nd; ++k)
                if (!m.dof_linear[k] && is_ancestor(&m, m.dof_joint[k], j))
                    for (int i = 0; i < 3; ++i) J[i * nd + k] = f.axes[3 * k + i];
        } else if (kind == CS_COM) {
            double total = f.com[3];
            if (!(total > 0.0)) return CS_NO_MASS;
            for (int r = 0; r < n; ++r) {
                int c = spec[3 + r];
                scratch_error[r] = data[c] - f.com[c];
            }
            for (int r = 0; r < n; ++r) e[r] = scratch_error[r];
            for (int k = 0; k < nd; ++k) {
                int owner = m.dof_joint[k];
                const double *s = f.subtrees + 4 * owner, *axis = f.axes + 3 * k;
                double column[3];
                if (m.dof_linear[k]) {
                    for (int i = 0; i < 3; ++i) column[i] = axis[i] * s[3];
                } else {
                    const double *origin = f.positions + 3 * owner;
                    double lever[3] = {s[0] - s[3] * origin[0], s[1] - s[3] * origin[1],
                                       s[2] - s[3] * origin[2]};
                    cross(axis, lever, column);
                }
                for (int r = 0; r < n; ++r) J[r * nd + k] = column[spec[3 + r]] / total;
            }
        } else {
            return CS_BAD_SIZE;
        }
        row += n;
    }
    return row == rows ? CS_OK : CS_BAD_SIZE;
}

CS_EXPORT int cs_levels(const int *ints, const double *doubles, const double *kin, int nt,
                        const int *spec_ints, const double *spec_doubles,
                        const double *stacking, const double *masks, int nl,
                        const int *level_tasks, int rows, double *jac, double *residual,
                        double *target, double *norms, double *scales) {
    Model m;
    int status = unpack(ints, doubles, &m);
    if (status != CS_OK) return status;
    if (nl < 0 || nt < 0) return CS_BAD_SIZE;
    int counted = 0;
    for (int k = 0; k < nl; ++k) {
        if (level_tasks[k] < 0) return CS_BAD_SIZE;
        counted += level_tasks[k];
    }
    if (counted != nt) return CS_BAD_SIZE;
    status = cs_tasks(ints, doubles, kin, nt, spec_ints, spec_doubles, rows, residual, jac);
    if (status != CS_OK) return status;
    int nd = m.nd, task = 0, row = 0;
    for (int k = 0; k < nl; ++k) {
        int first_row = row;
        double sq_level = 0.0, scale = 1.0, rotational = 0.0;
        for (int t = 0; t < level_tasks[k]; ++t, ++task) {
            int n = spec_ints[CS_TASK_INTS * task + 2];
            const double *how = stacking + CS_STACKING * task;
            double w = how[0], max_step = how[1];
            double *e = residual + row, *J = jac + (size_t)row * nd;
            double sq = 0.0;
            for (int i = 0; i < n; ++i) sq += e[i] * e[i];
            sq_level += sq;
            double norm = sqrt(sq);
            if (norm > max_step && max_step / norm < scale) scale = max_step / norm;
            const double *mask = how[2] != 0.0 ? masks + (size_t)nd * task : NULL;
            for (int i = 0; i < n; ++i) {
                double *Ji = J + (size_t)i * nd;
                for (int d = 0; d < nd; ++d) {
                    double v = mask ? Ji[d] * mask[d] : Ji[d];
                    Ji[d] = v * w;
                    if (!m.dof_linear[d]) rotational += Ji[d] * Ji[d];
                }
                e[i] *= w;
            }
            row += n;
        }
        for (int i = first_row; i < row; ++i) target[i] = scale * residual[i];
        norms[k] = sqrt(sq_level);
        scales[k] = row > first_row ? sqrt(rotational / (row - first_row)) : 0.0;
    }
    return CS_OK;
}

#define SLOT(type, value) ((type)(intptr_t)(value))

CS_EXPORT int cs_exact_step_packed(const long long *a, double rank_tol) {
    return cs_exact_step(
        (int)a[0], SLOT(const int *, a[1]), (int)a[2], (int)a[3], (int)a[4], (int)a[5],
        SLOT(const double *, a[6]), SLOT(const double *, a[7]), SLOT(const double *, a[8]),
        SLOT(const double *, a[9]), SLOT(const double *, a[10]), SLOT(const double *, a[11]),
        SLOT(const double *, a[12]), SLOT(const double *, a[13]), SLOT(const double *, a[14]),
        SLOT(const double *, a[15]), rank_tol, (int)a[16], (int)a[17], SLOT(const int *, a[18]),
        SLOT(const int *, a[19]), SLOT(double *, a[20]), SLOT(double *, a[21]),
        SLOT(int *, a[22]), SLOT(int *, a[23]), SLOT(int *, a[24]), SLOT(int *, a[25]),
        SLOT(int *, a[26]), SLOT(int *, a[27]), SLOT(double *, a[28]), (int)a[29], (int)a[30]);
}

CS_EXPORT int cs_evaluate(const long long *a, double *block) {
    const int *ints = SLOT(const int *, a[0]);
    const double *doubles = SLOT(const double *, a[1]);
    int nl = (int)a[7], rows = (int)a[9];
    if (nl < 0 || rows < 0) return CS_BAD_SIZE;
    for (int i = 10; i < CS_EVALUATE_SLOTS; ++i)
        if (a[i] < 0) return CS_BAD_SIZE;
    int status = cs_forward(ints, doubles, block + a[10], block);
    if (status != CS_OK) return status;
    double *residual = block + a[12];
    status = cs_levels(ints, doubles, block, (int)a[2], SLOT(const int *, a[3]),
                       SLOT(const double *, a[4]), SLOT(const double *, a[5]),
                       SLOT(const double *, a[6]), nl, SLOT(const int *, a[8]), rows,
                       block + a[11], residual, block + a[13], block + a[14], block + a[15]);
    if (status != CS_OK) return status;
    /* Each level's rows, as cs_levels stacked them (its tasks' rows, level by level). */
    const int *spec_ints = SLOT(const int *, a[3]), *level_tasks = SLOT(const int *, a[8]);
    double *weighted = block + a[16];
    int task = 0, row = 0;
    for (int k = 0; k < nl; ++k) {
        double sq = 0.0;
        for (int t = 0; t < level_tasks[k]; ++t, ++task)
            for (int i = 0; i < spec_ints[CS_TASK_INTS * task + 2]; ++i, ++row)
                sq += residual[row] * residual[row];
        weighted[k] = sqrt(sq);
    }
    return CS_OK;
}
