/* The solver's compiled kernel: forward kinematics, task errors and Jacobians.
 *
 * A flat C ABI (pointers to double and int arrays, int sizes, no structs) so that one ctypes
 * binding calls it the same way on every platform.  The numpy path of solver/skeleton.py and
 * solver/tasks.py is the reference: every function here computes what its numpy counterpart
 * does, to round-off.
 *
 * A skeleton is described by two packed arrays (built by solver/kernel/compiled.py):
 *   ints:    nj, nd, parents[nj] (-1 for a root), dof_joint[nd], dof_linear[nd] (0/1)
 *   doubles: offsets[nj*3], rest_rotations[nj*9] (row-major), dof_basis[nd*3],
 *            masses[nj], coms[nj*3]
 * Joints are listed parents first and each joint's dofs are consecutive, in joint order.  A
 * joint's rotation vector is the sum of basis * q over its rotational dofs (revolute: the
 * axis; swing: two vectors orthogonal to the twist axis; ball, free: the unit vectors), its
 * translation the sum over its linear dofs (a free joint's first three), applied in its rest
 * frame.
 *
 * The kinematics buffer written by cs_forward (CS_KINEMATICS_SIZE doubles):
 *   rotations[nj*9]  world orientation of each joint after its motion (row-major)
 *   positions[nj*3]  world position of each joint centre
 *   axes[nd*3]       world direction of each dof (rotation axis or translation)
 *   subtrees[nj*4]   per joint, the mass-weighted sum of its subtree's segment centres (3)
 *                    and the subtree's mass (1)
 *   com[4]           the world centre of mass (3) and the total mass (1)
 *
 * Return codes: CS_OK, CS_BAD_SIZE (a size or index out of range), CS_NO_MEMORY (scratch
 * memory of cs_exact_step refused), CS_NO_MASS (a centre of
 * mass asked of a massless skeleton).
 */
#ifndef COUPLED_SPINE_KERNEL_H
#define COUPLED_SPINE_KERNEL_H

#ifdef _WIN32
#define CS_EXPORT __declspec(dllexport)
#else
#define CS_EXPORT __attribute__((visibility("default")))
#endif

/* Bumped whenever a signature, a packed layout or a meaning changes. */
#define CS_ABI_VERSION 4

#define CS_OK 0
#define CS_BAD_SIZE -1
#define CS_NO_MASS -2
#define CS_NO_MEMORY -3

#define CS_KINEMATICS_SIZE(nj, nd) (16 * (nj) + 3 * (nd) + 4)

/* Task kinds of cs_tasks. */
#define CS_POSITION 0
#define CS_ORIENTATION 1
#define CS_COM 2

/* Values per task in cs_tasks' spec arrays. */
#define CS_TASK_INTS 6
#define CS_TASK_DOUBLES 12

#ifdef __cplusplus
extern "C" {
#endif

/* The version of this ABI (CS_ABI_VERSION). */
CS_EXPORT int cs_abi_version(void);

/* Forward kinematics at configuration q[nd] into kin (CS_KINEMATICS_SIZE doubles). */
CS_EXPORT int cs_forward(const int *ints, const double *doubles, const double *q, double *kin);

/* World rotations[b*nj*9] and positions[b*nj*3] of every joint at each of b configurations
 * qs[b*nd] (pose-major): the frames of cs_forward, without its axes and centres of mass. */
CS_EXPORT int cs_world_frames(const int *ints, const double *doubles, int b, const double *qs,
                              double *rotations, double *positions);

/* World points x[k*3] of k points, each fixed in its joint's frame (joints[k], locals[k*3]),
 * and their Jacobians jac[k*3*nd] (point-major, then row, then dof). */
CS_EXPORT int cs_point_jacobians(const int *ints, const double *doubles, const double *kin,
                                 int k, const int *joints, const double *locals, double *x,
                                 double *jac);

/* Errors and Jacobians of nt tasks stacked by rows, into err[rows] and jac[rows*nd].
 *   spec_ints[nt*CS_TASK_INTS]:       kind, joint (-1 for a centre of mass), rows, and the
 *                                     world components kept (three entries; a centre of mass
 *                                     may keep fewer than three, in any order)
 *   spec_doubles[nt*CS_TASK_DOUBLES]: the goal (9: a 3x3 row-major rotation for an
 *                                     orientation, else a point in the first 3) and the
 *                                     point fixed on the effector (3, position tasks)
 * rows must be the sum of the tasks' rows.  Errors are goal minus current value (an
 * orientation's: the rotation vector of goal times the current rotation's transpose); an
 * orientation's Jacobian is its frame's angular velocity per dof. */
CS_EXPORT int cs_tasks(const int *ints, const double *doubles, const double *kin, int nt,
                       const int *spec_ints, const double *spec_doubles, int rows, double *err,
                       double *jac);

/* Values per task in cs_levels' stacking array. */
#define CS_STACKING 3

/* The tasks' priority levels (solver/levels.py's stack_levels of their rows): the rows of cs_tasks
 * (the same spec arrays), the tasks listed level by level, most important level first, the
 * first level_tasks[0] tasks making the first of nl levels, and so on.
 *   stacking[nt*CS_STACKING]: per task the square root of its weight, its max_step (the
 *                             largest error norm its level's target takes whole: a level's
 *                             targets are scaled by the smallest max_step / norm of its
 *                             tasks, if below 1), and whether its dofs are masked (0/1)
 *   masks[nt*nd]:             per masked task, its dofs' factors (1: free, 0: not recruited)
 * Out: jac[rows*nd] the weighted (masked) rows, residual[rows] the weighted errors,
 *   target[rows] each level's residual scaled, norms[nl] each level's (unweighted) error norm,
 *   scales[nl] each level's scale (the root mean square norm of its rows over the rotational
 *   dofs, 0 for a level without rows). */
CS_EXPORT int cs_levels(const int *ints, const double *doubles, const double *kin, int nt,
                        const int *spec_ints, const double *spec_doubles,
                        const double *stacking, const double *masks, int nl,
                        const int *level_tasks, int rows, double *jac, double *residual,
                        double *target, double *norms, double *scales);

/* One exact prioritized step (solver/active_set.py's exact_step, step.c), branch for branch.
 *   nl levels of level_rows[nl] rows: their stacked weighted Jacobian jac[rows*n] and clamped
 *   targets target[rows]; basis[n*r] (row-major) and dq0[n] of the equalities; damping[nl];
 *   bands[nl] (NULL: none; NaN: none for that level); the hard rows A[m*n], AB[m*r], b[m],
 *   the first `user` of them user rows; joint_space[n] or NULL; rank_tol; cap (< 0: 4 r + 20);
 *   predict (0: the primal method alone); seeds: seed_counts[nl] (NULL: none) rows each,
 *   concatenated in seeds.
 * Out: dq[n], partial[nl*n] (dq once each level is solved), ranks[nl], each level's working
 *   set (working_counts[nl], concatenated in working, capacity nl*m), stats[5] = changes,
 *   capped, predictor iterations, recovered rows, active rows; recovered[m], active[m].
 * work[work_size]: scratch memory the caller keeps between calls (NULL, or too small: the
 *   rest is allocated per call); CS_STEP_WORK(n, r, m, rows) doubles always suffice.
 *   reuse: basis, A and AB are those of the last call with this workspace (their nonzeros,
 *   kept at its head, are not scanned again). */
#define CS_STEP_WORK(n, r, m, rows)                                                      \
    (7 * (m) * (r) + 6 * (m) * (m) + 2 * (r) * (r) + 4 * (rows) * (r) + (m) * (n) + \
     100 * ((m) + (r) + (n)) + \
     65536)

CS_EXPORT int cs_exact_step(int nl, const int *level_rows, int n, int r, int m, int user,
                            const double *jac, const double *target, const double *basis,
                            const double *dq0, const double *damping, const double *bands,
                            const double *A, const double *AB, const double *b,
                            const double *joint_space, double rank_tol, int cap, int predict,
                            const int *seed_counts, const int *seeds, double *dq,
                            double *partial, int *ranks, int *working_counts, int *working,
                            int *stats, int *recovered, int *active, double *work,
                            int work_size, int reuse);

/* Packed calls: each argument of a call in one array of 64-bit slots (an address, 0 for
 * NULL, or an integer), so that a caller whose every argument costs it time (ctypes: a
 * quarter of a microsecond each) makes one call of two arguments.  The slots keep their
 * functions' arguments' order. */

/* cs_exact_step's arguments but rank_tol, in its order, in call[CS_STEP_SLOTS]. */
#define CS_STEP_SLOTS 31

CS_EXPORT int cs_exact_step_packed(const long long *call, double rank_tol);

/* A trial's evaluation in one block of memory: cs_forward at the configuration kept in the
 * block, then cs_levels of its kinematics, then each level's weighted error norm.
 *   call[CS_EVALUATE_SLOTS]: ints, doubles (the skeleton), nt, spec_ints, spec_doubles,
 *     stacking, masks, nl, level_tasks, rows (cs_levels' arguments between the kinematics and
 *     the outputs), then the places (in doubles from the block's start) of the configuration
 *     (nd), of cs_levels' outputs jac, residual, target, norms and scales, and of the
 *     weighted norms (nl: the square root of the sum, in row order, of each level's squared
 *     weighted errors).
 *   block: the kinematics (CS_KINEMATICS_SIZE doubles) at its start, then what call places. */
#define CS_EVALUATE_SLOTS 17

CS_EXPORT int cs_evaluate(const long long *call, double *block);

#ifdef __cplusplus
}
#endif

#endif
