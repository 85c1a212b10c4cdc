/* The kernel's parity driver for platforms where Python cannot run it (linux-arm64 under
 * qemu-user, windows-x64 under wine): it reads a case file written by kernel_cases.py from
 * the numpy path and checks the kernel against it.
 *
 *     kernel_driver CASES            (compiled with kernel.c)
 *     kernel_driver CASES LIBRARY    (compiled with -DCS_DRIVER_LOADS_LIBRARY, Windows: the
 *                                     shipped DLL itself, loaded as the Python binding does)
 *
 * Prints the worst differences and exits 0 if every case is within TOLERANCE, 1 if not, 2 on a
 * malformed file. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "kernel.h"

#define TOLERANCE 1e-10

typedef int (*AbiVersion)(void);
typedef int (*Forward)(const int *, const double *, const double *, double *);
typedef int (*WorldFrames)(const int *, const double *, int, const double *, double *,
                           double *);
typedef int (*Tasks)(const int *, const double *, const double *, int, const int *,
                     const double *, int, double *, double *);

#ifdef CS_DRIVER_LOADS_LIBRARY
#define WIN32_LEAN_AND_MEAN
#include <windows.h>

static AbiVersion abi_version;
static Forward forward;
static Tasks tasks;
static WorldFrames world_frames;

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
    if (!abi_version || !forward || !tasks || !world_frames ||
        !GetProcAddress(library, "cs_point_jacobians")) {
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
    double worst_frames = 0.0, worst_tasks = 0.0;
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
        if (!(frame_error <= TOLERANCE && task_error <= TOLERANCE)) {
            ++failed;
            printf("%s: kinematics differ by %.3g, tasks by %.3g\n", name, frame_error,
                   task_error);
        }
        if (!(frame_error <= worst_frames)) worst_frames = frame_error;
        if (!(task_error <= worst_tasks)) worst_tasks = task_error;
        free(ints), free(doubles), free(q), free(spec_ints), free(spec_doubles), free(frames);
        free(errors), free(jacobian), free(kin), free(err), free(jac), free(batch_frames);
    }
    fclose(input);
    printf("%d/%d cases match numpy (worst difference: kinematics %.2g, tasks %.2g)\n",
           cases - failed, cases, worst_frames, worst_tasks);
    return failed ? 1 : 0;
}
