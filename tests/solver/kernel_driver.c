/* The kernel's parity driver for platforms where Python cannot run it (linux-arm64 under
 * qemu-user, windows-x64 under wine): it reads a case file written by kernel_cases.py from
 * the numpy path and checks the kernel against it.
 *
 *     kernel_driver CASES            (compiled with kernel.c)
 *     kernel_driver CASES LIBRARY    (compiled with -DCS_DRIVER_LOADS_LIBRARY, Windows: the
 *                                     shipped DLL itself, loaded as the Python binding does)
 *
 * The file holds kinematics cases (each with its tasks' levels, cs_levels, and the same by
 * cs_evaluate with its weighted norms), then exact-step cases (step_cases.py): a step matches
 * if its dq and partial steps are within TOLERANCE, with the same ranks, working sets (as
 * sets) and counts of changes, predictor iterations, recovered and active rows, and its packed
 * call (cs_exact_step_packed) gives the same outputs bit for bit.
 *
 * Prints the worst differences and exits 0 if every case is within TOLERANCE, 1 if not, 2 on a
 * malformed file. */
#include <math.h>
#include <stdio.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "kernel.h"

#define TOLERANCE 1e-10

typedef int (*AbiVersion)(void);
typedef int (*Forward)(const int *, const double *, const double *, double *);
typedef int (*WorldFrames)(const int *, const double *, int, const double *, double *,
                           double *);
typedef int (*Tasks)(const int *, const double *, const double *, int, const int *,
                     const double *, int, double *, double *);
typedef int (*Levels)(const int *, const double *, const double *, int, const int *,
                      const double *, const double *, const double *, int, const int *, int,
                      double *, double *, double *, double *, double *);
typedef int (*ExactStep)(int, const int *, int, int, int, int, const double *, const double *,
                         const double *, const double *, const double *, const double *,
                         const double *, const double *, const double *, const double *, double,
                         int, int, const int *, const int *, double *, double *, int *, int *,
                         int *, int *, int *, int *, double *, int, int);
typedef int (*ExactStepPacked)(const long long *, double);
typedef int (*Evaluate)(const long long *, double *);

#ifdef CS_DRIVER_LOADS_LIBRARY
#define WIN32_LEAN_AND_MEAN
#include <windows.h>

static AbiVersion abi_version;
static Forward forward;
static Tasks tasks;
static WorldFrames world_frames;
static ExactStep exact_step;
static Levels levels;
static ExactStepPacked exact_step_packed;
static Evaluate evaluate;

static int bind_kernel(const char *path) {
    HMODULE library = LoadLibraryA(path);
    if (!library) {
        printf("%s failed to load (error %lu)\n", path, (unsigned long)GetLastError());
        return 0;
    }
    abi_version = (AbiVersion)(void (*)(void))GetProcAddress(library, "cs_abi_version");
    forward = (Forward)(void (*)(void))GetProcAddress(library, "cs_forward");
    tasks = (Tasks)(void (*)(void))GetProcAddress(library, "cs_tasks");
    world_frames = (WorldFrames)(void (*)(void))GetProcAddress(library, "cs_world_frames");
    exact_step = (ExactStep)(void (*)(void))GetProcAddress(library, "cs_exact_step");
    levels = (Levels)(void (*)(void))GetProcAddress(library, "cs_levels");
    exact_step_packed =
        (ExactStepPacked)(void (*)(void))GetProcAddress(library, "cs_exact_step_packed");
    evaluate = (Evaluate)(void (*)(void))GetProcAddress(library, "cs_evaluate");
    if (!abi_version || !forward || !tasks || !world_frames || !exact_step || !levels ||
        !exact_step_packed || !evaluate || !GetProcAddress(library, "cs_point_jacobians")) {
        printf("%s does not export every cs_ function\n", path);
        return 0;
    }
    return 1;
}
#define ARGUMENTS 3
#else
static const AbiVersion abi_version = cs_abi_version;
static const Forward forward = cs_forward;
static const Tasks tasks = cs_tasks;
static const WorldFrames world_frames = cs_world_frames;
static const ExactStep exact_step = cs_exact_step;
static const Levels levels = cs_levels;
static const ExactStepPacked exact_step_packed = cs_exact_step_packed;
static const Evaluate evaluate = cs_evaluate;

static int bind_kernel(const char *unused) {
    (void)unused;
    return 1;
}
#define ARGUMENTS 2
#endif

static FILE *input;

static void malformed(const char *what) {
    fprintf(stderr, "kernel_driver: malformed case file (%s)\n", what);
    exit(2);
}

/* A line "count v1 v2 ..." of doubles, into a fresh array (at least one element). */
static double *read_doubles(int *count) {
    if (fscanf(input, "%d", count) != 1 || *count < 0) malformed("a count");
    double *values = malloc(sizeof(double) * (size_t)(*count + 1));
    if (!values) malformed("out of memory");
    for (int i = 0; i < *count; ++i)
        if (fscanf(input, "%lf", values + i) != 1) malformed("a double");
    return values;
}

static int *read_ints(int *count) {
    if (fscanf(input, "%d", count) != 1 || *count < 0) malformed("a count");
    int *values = malloc(sizeof(int) * (size_t)(*count + 1));
    if (!values) malformed("out of memory");
    for (int i = 0; i < *count; ++i)
        if (fscanf(input, "%d", values + i) != 1) malformed("an int");
    return values;
}

static double worst_difference(const double *a, const double *b, int n) {
    double worst = 0.0;
    for (int i = 0; i < n; ++i) {
        double d = fabs(a[i] - b[i]);
        if (!(d <= worst)) worst = d; /* (a NaN is the worst) */
    }
    return worst;
}

static int same_sets(const int *a, const int *b, int n) {
    for (int i = 0; i < n; ++i) {
        int found = 0;
        for (int j = 0; j < n && !found; ++j) found = a[i] == b[j];
        if (!found) return 0;
    }
    return 1;
}

#define ADDRESS(p) ((long long)(intptr_t)(p))

/* cs_evaluate of the case at q (a block of its kinematics, q and the outputs) against the
 * levels' expected values, its weighted norms against the expected residuals' norms. */
static double evaluated_case(const int *ints, const double *doubles, const double *q,
                             const int *spec_ints, const double *spec_doubles,
                             const double *stacking, const double *masks, int nt, int nl,
                             const int *level_tasks, int rows, const double *jac_ref,
                             const double *res_ref, const double *target_ref,
                             const double *norms_ref, const double *scales_ref) {
    int nj = ints[0], nd = ints[1];
    long long size = CS_KINEMATICS_SIZE(nj, nd), at_q = size, jac = size + nd;
    long long res = jac + (long long)rows * nd, target = res + rows, norms = target + rows;
    long long scales = norms + nl, weighted = scales + nl;
    double *block = malloc(sizeof(double) * (size_t)(weighted + nl + 1));
    if (!block) malformed("out of memory");
    memcpy(block + at_q, q, sizeof(double) * (size_t)nd);
    long long call[CS_EVALUATE_SLOTS] = {
        ADDRESS(ints), ADDRESS(doubles), nt, ADDRESS(spec_ints), ADDRESS(spec_doubles),
        ADDRESS(stacking), ADDRESS(masks), nl, ADDRESS(level_tasks), rows, at_q, jac, res,
        target, norms, scales, weighted};
    double worst = INFINITY;
    if (evaluate(call, block) == CS_OK) {
        double parts[6] = {worst_difference(block + jac, jac_ref, rows * nd),
                           worst_difference(block + res, res_ref, rows),
                           worst_difference(block + target, target_ref, rows),
                           worst_difference(block + norms, norms_ref, nl),
                           worst_difference(block + scales, scales_ref, nl), 0.0};
        int row = 0, task = 0;
        for (int k = 0; k < nl; ++k) {
            double sq = 0.0;
            for (int t = 0; t < level_tasks[k]; ++t, ++task)
                for (int i = 0; i < spec_ints[CS_TASK_INTS * task + 2]; ++i, ++row)
                    sq += res_ref[row] * res_ref[row];
            double d = fabs(block[weighted + k] - sqrt(sq));
            if (!(d <= parts[5])) parts[5] = d;
        }
        worst = 0.0;
        for (int i = 0; i < 6; ++i)
            if (!(parts[i] <= worst)) worst = parts[i];
    }
    free(block);
    return worst;
}

/* The levels of one kinematics case at its kinematics kin (and, by cs_evaluate, at its q):
 * their worst difference. */
static double levels_case(const int *ints, const double *doubles, const double *q,
                          const double *kin, int nd) {
    int n_spec_ints, n_spec_doubles, n_stacking, n_masks, nl, rows, n_jac, n_res, n_target;
    int n_norms, n_scales;
    int *spec_ints = read_ints(&n_spec_ints);
    double *spec_doubles = read_doubles(&n_spec_doubles), *stacking = read_doubles(&n_stacking);
    double *masks = read_doubles(&n_masks);
    int *level_tasks = read_ints(&nl);
    double *jac_ref = read_doubles(&n_jac), *res_ref = read_doubles(&rows);
    double *target_ref = read_doubles(&n_target), *norms_ref = read_doubles(&n_norms);
    double *scales_ref = read_doubles(&n_scales);
    n_res = rows;
    if (n_jac != rows * nd || n_target != rows || n_norms != nl || n_scales != nl)
        malformed("the levels' sizes");
    double *jac = malloc(sizeof(double) * (size_t)(rows * nd + 1));
    double *res = malloc(sizeof(double) * (size_t)(rows + 1));
    double *target = malloc(sizeof(double) * (size_t)(rows + 1));
    double *norms = malloc(sizeof(double) * (size_t)(nl + 1));
    double *scales = malloc(sizeof(double) * (size_t)(nl + 1));
    if (!jac || !res || !target || !norms || !scales) malformed("out of memory");
    double worst = INFINITY;
    if (levels(ints, doubles, kin, n_spec_ints / CS_TASK_INTS, spec_ints, spec_doubles,
               stacking, masks, nl, level_tasks, rows, jac, res, target, norms,
               scales) == CS_OK) {
        double parts[5] = {worst_difference(jac, jac_ref, n_jac),
                           worst_difference(res, res_ref, n_res),
                           worst_difference(target, target_ref, rows),
                           worst_difference(norms, norms_ref, nl),
                           worst_difference(scales, scales_ref, nl)};
        worst = 0.0;
        for (int i = 0; i < 5; ++i)
            if (!(parts[i] <= worst)) worst = parts[i];
        double packed = evaluated_case(ints, doubles, q, spec_ints, spec_doubles, stacking,
                                       masks, n_spec_ints / CS_TASK_INTS, nl, level_tasks,
                                       rows, jac_ref, res_ref, target_ref, norms_ref,
                                       scales_ref);
        if (!(packed <= worst)) worst = packed;
    }
    free(spec_ints), free(spec_doubles), free(stacking), free(masks), free(level_tasks);
    free(jac_ref), free(res_ref), free(target_ref), free(norms_ref), free(scales_ref);
    free(jac), free(res), free(target), free(norms), free(scales);
    return worst;
}

/* cs_exact_step_packed of a step's arguments: the outputs of cs_exact_step, bit for bit. */
static int packed_step_is_the_same(int nl, const int *level_rows, int n, int r, int m, int user,
                                   const double *jac, const double *target, const double *basis,
                                   const double *dq0, const double *damping, const double *bands,
                                   const double *A, const double *AB, const double *b,
                                   const double *joint, double rank_tol, int cap, int predict,
                                   const int *seed_counts, const int *seeds, const double *dq,
                                   const double *partial, const int *ranks, const int *counts,
                                   const int *working, const int *stats) {
    size_t cells = (size_t)(nl + 1) * (size_t)(m + 1);
    double *dq2 = calloc((size_t)(n + 1), sizeof(double));
    double *partial2 = calloc((size_t)(nl + 1) * (size_t)(n + 1), sizeof(double));
    int *ranks2 = calloc((size_t)(nl + 1), sizeof(int)), *counts2 = calloc((size_t)(nl + 1), sizeof(int));
    int *working2 = calloc(cells, sizeof(int)), *stats2 = calloc(5, sizeof(int));
    int *recovered2 = calloc((size_t)(m + 1), sizeof(int)), *active2 = calloc((size_t)(m + 1), sizeof(int));
    if (!dq2 || !partial2 || !ranks2 || !counts2 || !working2 || !stats2 || !recovered2 ||
        !active2)
        malformed("out of memory");
    long long call[CS_STEP_SLOTS] = {
        nl, ADDRESS(level_rows), n, r, m, user, ADDRESS(jac), ADDRESS(target), ADDRESS(basis),
        ADDRESS(dq0), ADDRESS(damping), ADDRESS(bands), ADDRESS(A), ADDRESS(AB), ADDRESS(b),
        ADDRESS(joint), cap, predict, ADDRESS(seed_counts), ADDRESS(seeds), ADDRESS(dq2),
        ADDRESS(partial2), ADDRESS(ranks2), ADDRESS(counts2), ADDRESS(working2), ADDRESS(stats2),
        ADDRESS(recovered2), ADDRESS(active2), 0, 0, 0};
    int same = exact_step_packed(call, rank_tol) == CS_OK;
    int used = 0;
    for (int i = 0; i < nl; ++i) used += counts[i];
    same = same && !memcmp(dq, dq2, sizeof(double) * (size_t)n) &&
           !memcmp(partial, partial2, sizeof(double) * (size_t)nl * (size_t)n) &&
           !memcmp(ranks, ranks2, sizeof(int) * (size_t)nl) &&
           !memcmp(counts, counts2, sizeof(int) * (size_t)nl) &&
           !memcmp(working, working2, sizeof(int) * (size_t)used) &&
           !memcmp(stats, stats2, sizeof(int) * 5);
    free(dq2), free(partial2), free(ranks2), free(counts2), free(working2), free(stats2);
    free(recovered2), free(active2);
    return same;
}

/* One exact-step case: its worst difference (INFINITY if anything but the numbers differs). */
static double step_case(void) {
    int nl, n, r, m, user, cap, predict, has_bands, has_joint, has_seeds, k;
    double rank_tol;
    if (fscanf(input, "%d %d %d %d %d %d %d %d %d %d %lf", &nl, &n, &r, &m, &user, &cap,
               &predict, &has_bands, &has_joint, &has_seeds, &rank_tol) != 11)
        malformed("a step's sizes");
    int *level_rows = read_ints(&k);
    double *jac = read_doubles(&k), *target = read_doubles(&k), *basis = read_doubles(&k);
    double *dq0 = read_doubles(&k), *damping = read_doubles(&k), *bands = read_doubles(&k);
    double *A = read_doubles(&k), *AB = read_doubles(&k), *b = read_doubles(&k);
    double *joint = read_doubles(&k);
    int *seed_counts = read_ints(&k), *seeds = read_ints(&k);
    double *dq_ref = read_doubles(&k), *partial_ref = read_doubles(&k);
    int *ranks_ref = read_ints(&k), *counts_ref = read_ints(&k), *working_ref = read_ints(&k);
    int *stats_ref = read_ints(&k);
    size_t cells = (size_t)(nl + 1) * (size_t)(m + 1);
    double *dq = malloc(sizeof(double) * (size_t)(n + 1));
    double *partial = malloc(sizeof(double) * (size_t)(nl + 1) * (size_t)(n + 1));
    int *ranks = malloc(sizeof(int) * (size_t)(nl + 1)), *counts = malloc(sizeof(int) * (size_t)(nl + 1));
    int *working = malloc(sizeof(int) * cells), *stats = malloc(sizeof(int) * 5);
    int *recovered = malloc(sizeof(int) * (size_t)(m + 1)), *active = malloc(sizeof(int) * (size_t)(m + 1));
    if (!dq || !partial || !ranks || !counts || !working || !stats || !recovered || !active)
        malformed("out of memory");
    double worst = INFINITY;
    if (exact_step(nl, level_rows, n, r, m, user, jac, target, basis, dq0, damping,
                   has_bands ? bands : NULL, A, AB, b, has_joint ? joint : NULL, rank_tol, cap,
                   predict, has_seeds ? seed_counts : NULL, seeds, dq, partial, ranks, counts,
                   working, stats, recovered, active, NULL, 0, 0) == CS_OK) {
        int same = 1, offset = 0;
        for (int i = 0; i < nl && same; ++i) {
            same = ranks[i] == ranks_ref[i] && counts[i] == counts_ref[i] &&
                   same_sets(working + offset, working_ref + offset, counts[i]);
            offset += counts[i];
        }
        for (int i = 0; i < 5 && same; ++i) same = stats[i] == stats_ref[i];
        if (same) same = packed_step_is_the_same(
            nl, level_rows, n, r, m, user, jac, target, basis, dq0, damping,
            has_bands ? bands : NULL, A, AB, b, has_joint ? joint : NULL, rank_tol, cap, predict,
            has_seeds ? seed_counts : NULL, seeds, dq, partial, ranks, counts, working, stats);
        if (same) {
            worst = worst_difference(dq, dq_ref, n);
            double parts = worst_difference(partial, partial_ref, nl * n);
            if (!(parts <= worst)) worst = parts;
        }
    }
    free(level_rows), free(jac), free(target), free(basis), free(dq0), free(damping);
    free(bands), free(A), free(AB), free(b), free(joint), free(seed_counts), free(seeds);
    free(dq_ref), free(partial_ref), free(ranks_ref), free(counts_ref), free(working_ref);
    free(stats_ref), free(dq), free(partial), free(ranks), free(counts), free(working);
    free(stats), free(recovered), free(active);
    return worst;
}

int main(int argc, char **argv) {
    if (argc != ARGUMENTS) {
        fprintf(stderr, ARGUMENTS == 2 ? "usage: kernel_driver CASES\n"
                                       : "usage: kernel_driver CASES LIBRARY\n");
        return 2;
    }
    if (!bind_kernel(argv[ARGUMENTS - 1])) return 1;
    if (abi_version() != CS_ABI_VERSION) {
        printf("ABI version %d, expected %d\n", abi_version(), CS_ABI_VERSION);
        return 1;
    }
    input = fopen(argv[1], "r");
    if (!input) malformed("cannot open it");
    int cases, failed = 0;
    double worst_frames = 0.0, worst_tasks = 0.0, worst_levels = 0.0;
    if (fscanf(input, "%d", &cases) != 1) malformed("the case count");
    for (int c = 0; c < cases; ++c) {
        char name[256];
        if (fscanf(input, " %255[^\n]", name) != 1) malformed("a case name");
        int n_ints, n_doubles, n_q, n_spec_ints, n_spec_doubles, n_frames, rows, n_jac;
        int *ints = read_ints(&n_ints);
        double *doubles = read_doubles(&n_doubles), *q = read_doubles(&n_q);
        int *spec_ints = read_ints(&n_spec_ints);
        double *spec_doubles = read_doubles(&n_spec_doubles);
        double *frames = read_doubles(&n_frames), *errors = read_doubles(&rows);
        double *jacobian = read_doubles(&n_jac);
        if (n_ints < 2) malformed("a skeleton");
        int nj = ints[0], nd = ints[1], nt = n_spec_ints / CS_TASK_INTS;
        if (n_q != nd || n_frames != 12 * nj + 3 * nd || n_jac != rows * nd) malformed("sizes");
        double *kin = malloc(sizeof(double) * (size_t)CS_KINEMATICS_SIZE(nj, nd));
        double *err = malloc(sizeof(double) * (size_t)(rows + 1));
        double *jac = malloc(sizeof(double) * (size_t)(rows * nd + 1));
        double *batch_frames = malloc(sizeof(double) * (size_t)(12 * nj + 1));
        if (!kin || !err || !jac || !batch_frames) malformed("out of memory");
        double frame_error = INFINITY, task_error = INFINITY;
        if (forward(ints, doubles, q, kin) == CS_OK &&
            world_frames(ints, doubles, 1, q, batch_frames, batch_frames + 9 * nj) == CS_OK) {
            double once = worst_difference(batch_frames, frames, 12 * nj); /* the batch of one */
            frame_error = worst_difference(kin, frames, n_frames);
            if (!(once <= frame_error)) frame_error = once;
            if (tasks(ints, doubles, kin, nt, spec_ints, spec_doubles, rows, err, jac) == CS_OK) {
                double e = worst_difference(err, errors, rows);
                double j = worst_difference(jac, jacobian, rows * nd);
                task_error = e > j ? e : j;
            }
        }
        double level_error = levels_case(ints, doubles, q, kin, nd);
        if (!(frame_error <= TOLERANCE && task_error <= TOLERANCE && level_error <= TOLERANCE)) {
            ++failed;
            printf("%s: kinematics differ by %.3g, tasks by %.3g, levels by %.3g\n", name,
                   frame_error, task_error, level_error);
        }
        if (!(frame_error <= worst_frames)) worst_frames = frame_error;
        if (!(task_error <= worst_tasks)) worst_tasks = task_error;
        if (!(level_error <= worst_levels)) worst_levels = level_error;
        free(ints), free(doubles), free(q), free(spec_ints), free(spec_doubles), free(frames);
        free(errors), free(jacobian), free(kin), free(err), free(jac), free(batch_frames);
    }
    int steps, failed_steps = 0;
    double worst_steps = 0.0;
    if (fscanf(input, "%d", &steps) != 1) malformed("the step count");
    for (int c = 0; c < steps; ++c) {
        char name[256];
        if (fscanf(input, " %255[^\n]", name) != 1) malformed("a step's name");
        double worst = step_case();
        if (!(worst <= TOLERANCE)) {
            ++failed_steps;
            printf("%s: the exact step differs by %.3g\n", name, worst);
        }
        if (!(worst <= worst_steps)) worst_steps = worst;
    }
    fclose(input);
    printf("%d/%d cases and %d/%d exact steps match numpy (worst difference: kinematics %.2g, "
           "tasks %.2g, levels %.2g, steps %.2g)\n", cases - failed, cases,
           steps - failed_steps, steps, worst_frames, worst_tasks, worst_levels, worst_steps);
    return failed || failed_steps ? 1 : 0;
}
