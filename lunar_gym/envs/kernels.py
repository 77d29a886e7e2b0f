"""The environment's step and reset as one numba kernel call per batch, composed of the core kernels.

A step of row i: the impulse, the truth over the control interval
(:func:`lunar_gym.core.dopri.propagate`, error-controlled, with the disturbance of
:mod:`lunar_gym.core.disturbance` held over its slots), the truth's nearest family point
(:func:`lunar_gym.core.family.project_point`), the measurement and the filter with its own model
(:func:`lunar_gym.core.measurement.simulate`, :func:`lunar_gym.core.ekf.filter_step` with the
:class:`~lunar_gym.navigation.EKF`'s parameters), the estimate's family point; then termination,
reward (:mod:`lunar_gym.envs.reward`) and the observation of every row. In the ephemeris world
(``params.ephemeris``) the truth is :func:`lunar_gym.core.nbody.propagate_rotating` instead, and
with a baseline reference (``params.baseline``) both projections are the baseline's nearest point
(:func:`lunar_gym.core.trajectory.nearest`) and the intervals follow the decision schedule
(:data:`WorldArrays`: the ephemeris table, the baseline's table, the schedule; empty arrays in the
CR3BP). Each row runs the same
per-row function (``_step_row``) whatever the batch's size and whichever thread runs it
(the threads of a large batch claim its rows as they go, see ``_in_parallel``), so results
do not depend on the batch.

A kernel takes its arguments in three records (numba accepts named tuples): :data:`Batch`, what
the call does (the rows to step, the rows to start and their draws); :data:`Rows`, the episodes'
state and inputs, one entry per env row; :data:`Constants`, the simulator's constants. Adding a
per-row array is one field of :data:`Rows`. Inside a call each thread works with a
:data:`Context` (the constants it reads and its scratch).
"""

from __future__ import annotations

import math
import os
from collections import namedtuple
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
from numba.core import cgutils, types
from numba.extending import intrinsic

from lunar_gym.core import (
    crossings,
    dopri,
    ekf,
    family,
    groundtrack,
    linalg,
    maneuver,
    measurement,
    nbody,
    trajectory,
)
from lunar_gym.core import disturbance as dist
from lunar_gym.core.angles import nu_angle, wrap_angle
from lunar_gym.core.cr3bp import SUN_SIZE
from lunar_gym.envs.reward import reward
from lunar_gym.envs.spec import Termination

__all__ = [
    "Batch",
    "Rows",
    "Constants",
    "WorldArrays",
    "ObservationMap",
    "Context",
    "specialised",
    "StepReset",
    "step_reset_serial",
    "observe",
    "gather",
    "BLOCK",
]

#: Rows per part of a batch split between threads at least; smaller batches run serially.
BLOCK = 4

#: What one kernel call does: step the rows ``tasks[:n_step]``, start episodes in the rows
#: ``tasks[n_step:]`` from ``draws`` (records of :data:`~lunar_gym.envs.spec.RESET_DRAWS`, in that
#: order; with ``n_normals`` >= 0 their random numbers are drawn by the kernel), each new episode
#: coasting ``coast`` intervals with no impulse. A plain step is a batch with no new episode.
Batch = namedtuple("Batch", "tasks n_step draws n_normals coast")
#: The episodes, one entry per env row: ``S`` the states (records of
#: :func:`~lunar_gym.envs.spec.episode_dtype`) and ``Sf`` the same memory read as a float array
#: (the observation and info maps address its columns), ``C`` the counters
#: (:data:`~lunar_gym.envs.spec.COUNTERS`), ``obs`` (N, size), ``done`` (N, 2) (terminated,
#: truncated), the step's ``actions`` (N, 3), ``gens`` (a numba typed List of each row's
#: ``numpy.random.Generator``), the per-step draws ``normals`` (N, hold_slots, 3) and ``noise``
#: (N, 3), stored by position in the batch, ``disturbance``, each episode's record
#: (:data:`lunar_gym.core.disturbance.EPISODE`), and ``filters``, each row's ground-tracking
#: filter (:data:`lunar_gym.core.groundtrack.FILTER`, Moon-centred ICRF; unused without it).
Rows = namedtuple("Rows", "S C Sf obs done actions gens normals noise disturbance filters")
#: A simulator's constants: ``params`` (one :data:`~lunar_gym.envs.spec.PARAMS` record),
#: ``ekf_params`` (the filter's, :class:`~lunar_gym.navigation.EKF`), the family ``model``
#: (:class:`lunar_gym.core.family.FamilyData`), ``world`` (:data:`WorldArrays`), ``period`` (the
#: model's period spline over chi), ``obs_map`` (:data:`ObservationMap`), ``p0`` (the start's
#: covariance, n_est x n_est) and ``max_steps``.
Constants = namedtuple("Constants", "params ekf_params model world period obs_map p0 max_steps")
#: The world truth's arrays: the ephemeris table (:mod:`lunar_gym.core.nbody`), the baseline's
#: table (:mod:`lunar_gym.core.trajectory`) and the decision schedule (TU); with ground tracking
#: the models' ephemeris table (the truth's SRP may differ), the measurement table and the tracking
#: constants (one :data:`lunar_gym.core.groundtrack.PARAMETERS` record); with the operations'
#: figures the baseline's perilune times (TU). Empty where unused.
WorldArrays = namedtuple(
    "WorldArrays", "ephemeris baseline schedule models_ephemeris measurements tracking perilunes"
)
#: The observation's map (:class:`~lunar_gym.envs.spec.ObservationLayout`): per entry its source
#: and reference columns of ``Sf`` (-1: none), offset, scale and shift.
ObservationMap = namedtuple("ObservationMap", "source reference offset scale shift")
#: What one thread reads in a call: the constants ``p`` (a PARAMS record) and ``ekf``, the
#: ``model``, ``world`` and ``period`` of :data:`Constants`, and its scratch ``ws``.
Context = namedtuple("Context", "p ekf model world period ws")
#: One thread's scratch arrays.
Workspace = namedtuple("Workspace", "x xe Pe xo Po z e L y family acc sun x_new dv dv_out od")


@numba.njit(cache=True)
def _workspace(model, n_est, nhold):
    """One thread's scratch: views of one allocation (a kernel call makes one per thread, so
    the single env's step pays one allocation instead of 15) and the family model's scratch."""
    n2 = n_est * n_est
    buf = np.empty(2 * n_est + 2 * n2 + 3 * nhold + SUN_SIZE + 76)
    x = buf[0:6]  # a state to project
    xe = buf[6 : 6 + n_est]  # the filter's input and output
    o = 6 + n_est
    Pe = buf[o : o + n2].reshape((n_est, n_est))
    o += n2
    xo = buf[o : o + n_est]
    o += n_est
    Po = buf[o : o + n2].reshape((n_est, n_est))
    o += n2
    z = buf[o : o + 4]  # a measurement
    e = buf[o + 4 : o + 10]  # the estimation error, the NEES's Cholesky factor and scratch
    L = buf[o + 10 : o + 46].reshape((6, 6))
    y = buf[o + 46 : o + 52]
    o += 52
    acc = buf[o : o + 3 * nhold].reshape((nhold, 3))  # the accelerations held over the slots
    o += 3 * nhold
    sun = buf[o : o + SUN_SIZE]  # the Sun's parameters
    o += SUN_SIZE
    x_new = buf[o : o + 6]  # the propagated truth
    dv = buf[o + 6 : o + 9]  # the impulse commanded
    dv_out = buf[o + 9 : o + 12]  # the impulse delivered
    od = buf[o + 12 : o + 18]  # the orbit-determination error's normals
    return Workspace(x, xe, Pe, xo, Po, z, e, L, y, family.make_scratch(model), acc, sun, x_new,
                     dv, dv_out, od)  # fmt: skip


@numba.njit(cache=True, inline="always")
def _project(x, chi0, point, ctx):
    """The nearest family point of the state x (6) from (chi0, x's own nu), written to point (6);
    returns (chi, nu, position distance, velocity distance)."""
    p, ws = ctx.p, ctx.ws
    chi, nu, _, _, _ = family.project_point(
        ctx.model, x, p.metric, chi0, nu_angle(x[0], x[1], x[2], p.nu_coefficients),
        p.projection_tol, p.projection_max_iter, ws.family,
    )  # fmt: skip
    res = ws.family.point
    for k in range(6):
        point[k] = res[0, k]
    dr, dv = family.distances(x, res)
    return chi, nu, dr, dv


@numba.njit(cache=True, inline="always")
def _project_baseline(x, t, phase, point, ctx):
    """With ``reference="baseline"``: the baseline's point nearest to the state x (6) in position,
    searched from the time t + phase, into point (6); returns (chi, nu, position distance,
    velocity distance, phase) with chi the baseline member's, nu the point's angle and phase
    the point's time minus t."""
    p = ctx.p
    tau = trajectory.nearest(ctx.world.baseline, p.ref_step, x, t + phase, p.ref_window,
                             p.projection_max_iter, p.ref_tol, point)  # fmt: skip
    dr = dv = 0.0
    for k in range(3):
        dr += (x[k] - point[k]) ** 2
        dv += (x[3 + k] - point[3 + k]) ** 2
    nu = nu_angle(point[0], point[1], point[2], p.nu_coefficients)
    return p.start_chi[0], nu, math.sqrt(dr), math.sqrt(dv), tau - t


@numba.njit(cache=True, inline="always")
def _project_truth(row, ctx):
    """The truth's family point (or baseline point), (chi, nu) and distances (the state-space one
    with the metric's velocity weight)."""
    x = ctx.ws.x
    for k in range(6):
        x[k] = row.truth[k]
    if ctx.p.baseline:
        row.chi, row.nu, dr, dv, row.phase = _project_baseline(x, row.t, row.phase, row.point,
                                                               ctx)  # fmt: skip
    else:
        row.chi, row.nu, dr, dv = _project(x, row.chi, row.point, ctx)
    row.position_distance, row.velocity_distance = dr, dv
    vw = ctx.p.metric[3]
    row.distance = math.sqrt(dr * dr + (vw * dv) * (vw * dv))


@numba.njit(cache=True)
def _tracked_estimate(row, f, ctx):
    """The ground-tracking filter's estimate of one row, in the rotating frame, and its NEES.

    Not inlined into :func:`_filter`: compiled there, this call made every filter step of the
    envs without tracking markedly slower (``benchmarks/env_step.py`` shows it).
    """
    p, ws = ctx.p, ctx.ws
    est, cov = row.est, row.cov
    groundtrack.rotating_estimate(f, ctx.world.models_ephemeris, p.mu, p.eph_offset, est, cov)
    e = ws.e
    for k in range(6):
        e[k] = est[k] - row.truth[k]
    row.nees = linalg.nees(e, cov, 6, ws.L, ws.y)


@numba.njit(cache=True)
def _start_tracking(f, truth, draws, ctx):
    """The ground-tracking filter of a new episode (its prior about the truth, from the draws'
    estimate error); a function of its own for the reason :func:`_tracked_estimate` is."""
    p = ctx.p
    groundtrack.start_filter(f, truth, 0.0, ctx.world.models_ephemeris, p.mu, p.eph_offset,
                             ctx.world.tracking[0].prior, draws.estimate_error)  # fmt: skip


@numba.njit(cache=True, inline="always")
def _filter(row, f, noise, od, mode, h, ctx):
    """Measurement, filter call (``mode``, steps of ``h``), NEES and the estimate's family point of
    one row.

    Without navigation the estimate is the truth, plus with the OD error model an error of the
    model's sigmas per axis from the normals ``od`` (6), with the diagonal covariance it implies.
    Returns False, leaving the estimate as it was, when the measurement or the filter fails.
    """
    p, ws = ctx.p, ctx.ws
    est, cov = row.est, row.cov
    n = est.shape[0]
    if p.tracking:
        _tracked_estimate(row, f, ctx)
    elif p.navigation:
        if not measurement.simulate(row.truth, noise, p.observer, p.range_sigma, p.los_sigma, ws.z):
            return False
        xe, Pe, xo, Po = ws.xe, ws.Pe, ws.xo, ws.Po
        for a in range(n):
            xe[a] = est[a]
            for b in range(n):
                Pe[a, b] = cov[a, b]
        code, q = ekf.filter_step(xe, Pe, ws.z, ctx.ekf, h, p.filter_substeps, mode, xo, Po)
        if code != ekf.Status.OK:
            return False
        row.nis = q
        for a in range(n):
            est[a] = xo[a]
            for b in range(n):
                cov[a, b] = Po[a, b]
        e = ws.e
        for k in range(6):
            e[k] = xo[k] - row.truth[k]
        row.nees = linalg.nees(e, Po, 6, ws.L, ws.y)
    else:
        for k in range(6):
            est[k] = row.truth[k]
        if p.od_errors:
            for a in range(n):
                for b in range(n):
                    cov[a, b] = 0.0
            e = ws.e
            for k in range(6):
                sigma = p.od_position_sigma if k < 3 else p.od_velocity_sigma
                e[k] = sigma * od[k]
                est[k] += e[k]
                cov[k, k] = sigma * sigma
            row.nees = linalg.nees(e, cov, 6, ws.L, ws.y)
    if p.project_estimate:
        x = ws.x
        for k in range(6):
            x[k] = est[k]
        if p.baseline:
            row.est_chi, row.est_nu, _, _, _ = _project_baseline(x, row.t, row.phase,
                                                                 row.est_point, ctx)  # fmt: skip
        else:
            row.est_chi, row.est_nu, _, _ = _project(x, row.est_chi, row.est_point, ctx)
    else:
        for k in range(6):
            row.est_point[k] = row.point[k]
        row.est_chi, row.est_nu = row.chi, row.nu
    return True


@numba.njit(cache=True)
def _track(row, f, dv, ctx, g, x_new):
    """Ground tracking over the row's interval: the commanded impulse dv (VU) and, with execution
    errors, its delivery's covariance into the filter f; then the truth (``row.truth``, the
    impulse delivered) and the filter through the interval's measurements
    (:func:`lunar_gym.core.groundtrack.track_interval`), the truth at the interval's end into
    x_new (rotating frame). Returns the truth's steps, -1 when it failed, -2 when the filter
    did (x_new is then the truth's)."""
    p, world = ctx.p, ctx.world
    eph = world.ephemeris
    delivery = np.zeros((6, 6))
    if p.execution_errors:
        maneuver.add_execution_covariance(dv, p.dv_error_fraction, p.dv_error_fixed,
                                          p.dv_pointing, delivery, 3)  # fmt: skip
    groundtrack.apply_impulse(f, dv, delivery[3:, 3:], world.models_ephemeris, p.mu, p.eph_offset)
    xi = np.empty(6)
    xo = np.empty(6)
    nbody.to_inertial_one(eph, row.t + p.eph_offset, p.mu, row.truth, xi)
    steps, used, ok = groundtrack.track_interval(xi, row.t, row.t + row.dt, eph,
                                                 world.models_ephemeris, world.measurements,
                                                 world.tracking[0], f, g, xo)  # fmt: skip
    if steps < 0:
        return -1
    nbody.to_rotating_one(eph, row.t + row.dt + p.eph_offset, p.mu, xo, x_new)
    row.tracked = used
    return steps if ok else -2


@numba.njit(cache=True)
def _perilune(row, ctx):
    """The perilune passage inside the row's interval from the truth at its start (rotating
    frame, the impulse delivered): its x-z plane crossing closer to the Moon than
    ``p.perilune_radius`` (:func:`lunar_gym.core.crossings.plane_crossings_ephemeris`), timed
    against the baseline's nearest perilune crossing (``WorldArrays.perilunes``) into
    ``row.perilune_offset`` (TU); left as it was when the interval holds none."""
    p = ctx.p
    times = ctx.world.perilunes
    if times.shape[0] == 0:
        return
    out = np.empty((4, 7))
    found = crossings.plane_crossings_ephemeris(row.truth, row.t + p.eph_offset, p.mu,
                                                ctx.world.ephemeris, row.dt / 40.0, 4, 40,
                                                p.truth_tolerance, out)  # fmt: skip
    for j in range(found):
        if out[j, 0] > row.dt:
            break
        dx = out[j, 1] - p.moon_x
        if math.sqrt(dx * dx + out[j, 2] ** 2 + out[j, 3] ** 2) < p.perilune_radius:
            tc = row.t + out[j, 0]
            k = min(max(np.searchsorted(times, tc), 1), times.shape[0] - 1)
            if tc - times[k - 1] < times[k] - tc:
                k -= 1
            row.perilune_offset = tc - times[k]
            return


@numba.njit(cache=True, error_model="numpy")
def _step_row(r, tasks, R, ctx):
    """Position r of ``tasks``: impulse, truth, projection, measurement and filter, projection
    (the arrays are :data:`Rows` ``R``'s).

    A row whose truth cannot be propagated (it reached a primary) keeps its pre-step state and is
    marked diverged; so is a row whose filter call fails. The truth is projected in every case, so
    the distance reported is always that of the state reported. Row i first draws from its own
    generator ``gens[i]`` (numba's draws are numpy's, bit for bit) the white disturbance's normals
    (``normals`` (m, hold_slots, 3), or (m, 0, 3)) and then the measurement noise (``noise`` (m,
    3)), both stored by position r, then, with the OD error model, its six normals, and with
    execution errors the four normals of the impulse (drawn whatever the command, so that the
    draws do not depend on the policy).

    The impulse: the action clipped to +-1 per axis times ``dv_max``, none if smaller than
    ``dv_min``; the truth receives it as delivered (:func:`lunar_gym.core.maneuver.execute`), the
    estimate as commanded, with the delivery's covariance added to the filter's. The impulse
    counted (``last_dv``, ``dv_total``) is the delivered one.
    """
    p, ws = ctx.p, ctx.ws
    normals, noise, disturbance = R.normals, R.noise, R.disturbance
    nhold, nsub = p.hold_slots, p.filter_substeps
    dv, sent, acc, x_new = ws.dv, ws.dv_out, ws.acc, ws.x_new
    i = tasks[r]
    row, cnt = R.S[i], R.C[i]
    g = R.gens[i]
    for j in range(normals.shape[1]):
        for k in range(3):
            normals[r, j, k] = g.standard_normal()
    for k in range(3):
        noise[r, k] = g.standard_normal()
    cnt.reason = Termination.NONE
    dist.held_accelerations(disturbance[i], row.t, row.dt, nhold, normals[r], acc)
    for k in range(3):
        dv[k] = min(max(R.actions[i, k], -1.0), 1.0) * p.dv_max
    size = math.sqrt(dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2])
    if size < p.dv_min:
        dv[0] = dv[1] = dv[2] = size = 0.0
    if p.od_errors:
        for k in range(6):
            ws.od[k] = g.standard_normal()
    if p.execution_errors:
        n0, n1, n2, n3 = g.standard_normal(), g.standard_normal(), g.standard_normal(), \
            g.standard_normal()  # fmt: skip
        size = maneuver.execute(dv, n0, n1, n2, n3, p.dv_error_fraction, p.dv_error_fixed,
                                p.dv_pointing, sent)  # fmt: skip
    else:
        for k in range(3):
            sent[k] = dv[k]
    row.last_dv = size
    row.dv_total += size
    if p.mission_info and size > 0.0:
        row.maneuvers += 1.0
    truth = row.truth
    for k in range(3):
        truth[3 + k] += sent[k]
    f = R.filters[i]
    filter_failed = False
    if p.mission_info:
        _perilune(row, ctx)
    if p.tracking:
        steps = _track(row, f, dv, ctx, g, x_new)
        filter_failed = steps == -2
        if filter_failed:
            steps = 0
    elif p.ephemeris:
        steps = nbody.propagate_rotating(truth, row.t + p.eph_offset, row.dt, p.mu,
                                         ctx.world.ephemeris, acc, p.truth_tolerance, x_new)  # fmt: skip
    elif dist.sun_parameters(disturbance[i], row.t, ws.sun):
        steps = dopri.propagate(truth, row.dt, p.mu, acc, ws.sun, p.truth_tolerance, x_new)
    else:
        steps = dopri.propagate(truth, row.dt, p.mu, acc, None, p.truth_tolerance, x_new)
    ok = steps >= 0
    for k in range(6):
        ok = ok and math.isfinite(x_new[k])
    if ok:
        for k in range(6):
            truth[k] = x_new[k]
        for k in range(3):
            row.est[3 + k] += dv[k]
        if p.execution_errors and p.navigation:
            maneuver.add_execution_covariance(dv, p.dv_error_fraction, p.dv_error_fixed,
                                              p.dv_pointing, row.cov, 3)  # fmt: skip
    else:  # reached a primary within the interval: undo the impulse, keep the state, end
        for k in range(3):
            truth[3 + k] -= sent[k]
        cnt.reason = Termination.DIVERGED
    row.t += row.dt  # (before the projection: a baseline's nearest point is searched from it)
    _project_truth(row, ctx)
    if ok and (filter_failed or not _filter(row, f, noise[r], ws.od, ekf.MODE_STEP,
                                            row.dt / nsub, ctx)):  # fmt: skip
        cnt.reason = Termination.DIVERGED  # the filter failed (not the truth)
    cnt.steps += 1
    schedule = ctx.world.schedule
    if schedule.shape[0] > 0:  # the next interval of the decision schedule
        k = min(np.searchsorted(schedule, row.t + 1e-9) - 1, schedule.shape[0] - 2)
        row.dt = schedule[k + 1] - schedule[k]


def _counter_item(context, builder, signature, args):
    """The pointer to counter[index] of an atomic intrinsic's arguments (counter, index, ...)."""
    ary = context.make_array(signature.args[0])(context, builder, args[0])
    return cgutils.get_item_pointer(context, builder, signature.args[0], ary, [args[1]])


def _is_counter(counter) -> bool:
    return isinstance(counter, types.Array) and counter.dtype == types.int64


@intrinsic
def _atomic_add(typingctx, counter, index, value):
    """counter[index] += value as one atomic operation (sequentially consistent); returns the
    value before. ``counter`` a contiguous int64 array, shared between threads."""
    if not _is_counter(counter):
        return None

    def codegen(context, builder, signature, args):
        ptr = _counter_item(context, builder, signature, args)
        return builder.atomic_rmw("add", ptr, args[2], "seq_cst")

    return types.int64(counter, types.intp, types.int64), codegen


@intrinsic
def _atomic_load(typingctx, counter, index):
    """counter[index] read as one atomic operation (acquire: what the thread that wrote it had
    written before is visible), so that a loop reading it sees another thread's writes."""
    if not _is_counter(counter):
        return None

    def codegen(context, builder, signature, args):
        return builder.load_atomic(_counter_item(context, builder, signature, args), "acquire", 8)

    return types.int64(counter, types.intp), codegen


@numba.njit(cache=True, inline="always")
def _claim(counter, m):
    """The next positions [start, end) of a batch of m for this thread (start >= m: none left).

    ``counter`` = (positions claimed, positions finished, threads sharing), int64, shared by
    the threads of one call. Guided: each claim takes 1 / (2 threads) of what is left, at least
    one position, so the threads first work through long contiguous runs of rows (adjacent rows
    share cache lines: interleaved single rows made both threads write the same lines) and end
    on single rows, which keeps them balanced.
    """
    size = max(1, (m - _atomic_load(counter, 0)) // (2 * counter[2]))
    start = _atomic_add(counter, 0, size)
    return start, min(start + size, m)


@numba.njit(cache=True, inline="always")
def _counter(threads):
    """A batch's counter for ``threads`` threads, none claimed or finished (see :func:`_claim`)."""
    counter = np.zeros(3, dtype=np.int64)
    counter[2] = threads
    return counter


@numba.njit(cache=True, nogil=True)
def _wait_finished(counter, m, spins):
    """Whether all m positions of ``counter`` were finished, read up to ``spins`` times (a
    finished batch is seen at once; otherwise this thread spins while the others end their
    last rows, without the wake-up of a blocking wait)."""
    for _ in range(spins):
        if _atomic_load(counter, 1) >= m:
            return True
    return False


_POOL: list = [None, 0]  # the worker threads of the batches and the process that made them
#: Reads of the finished count before the caller blocks on the workers' futures (milliseconds of
#: spinning at most: the workers' last rows take tens of microseconds).
SPINS = 1_000_000


def _in_parallel(kernel, m: int, per_part: int, args) -> None:
    """kernel(counter, *args) in this thread and in workers, sharing the positions 0 <= r < m.

    As many threads as numba may use (NUMBA_NUM_THREADS), with at least ``per_part`` positions
    each. Each thread claims runs of positions from ``counter`` (:func:`_claim`: a share of what
    is left, down to single positions) until none is left, so the work is balanced whatever the
    rows cost and however late a worker starts (a worker woken from its queue starts tens of
    microseconds after this thread); which thread runs a row does not change its result. This
    thread then waits until every position is finished. The kernels release the GIL; idle workers
    wait on a queue instead of spinning, so a busy machine does not stall every call (numba's
    OpenMP pool spins between parallel regions).
    """
    parts = max(1, min(numba.config.NUMBA_NUM_THREADS, m // per_part))
    counter = _counter(parts)
    if parts == 1:
        kernel(counter, *args)
        return
    if _POOL[0] is None or _POOL[1] != os.getpid():  # none yet, or inherited through a fork
        _POOL[:] = ThreadPoolExecutor(numba.config.NUMBA_NUM_THREADS - 1, "lunar_gym"), os.getpid()
    futures = [_POOL[0].submit(kernel, counter, *args) for _ in range(1, parts)]
    kernel(counter, *args)
    if not _wait_finished(counter, m, SPINS):  # a worker is slow, or failed: its error is raised
        for f in futures:
            f.result()
    # (a worker that had not started by then finds no position left and returns)


def specialised(kernel, args):
    """The compiled specialisation of the numba ``kernel`` for the types of ``args`` (compiled, or
    loaded from numba's cache, if need be), to be called without numba's per-call type dispatch.

    Only for arguments of exactly these types (dtype, dimensions, layout): it converts nothing,
    so its callers hold the arrays they pass, and their types, fixed.
    """
    return kernel.compile(tuple(numba.typeof(a) for a in args))


@numba.njit(cache=True, error_model="numpy")
def _reset_row(draws, row, cnt, f, K, ctx):
    """Start the episode of one row from its draws (a :data:`~lunar_gym.envs.spec.RESET_DRAWS`
    record); False when the filter's first update failed."""
    p = ctx.p
    res = ctx.ws.family.point
    # as numpy's Generator.uniform(lo, hi) makes them from its random() numbers
    chi = p.start_chi[0] + p.start_chi[1] * draws.start[0]
    nu = p.start_nu[0] + p.start_nu[1] * draws.start[1]
    if not math.isnan(draws.chi):  # the start asked for in reset(options=...)
        chi = draws.chi
    if not math.isnan(draws.nu):
        nu = draws.nu
    if p.baseline:  # the baseline's start
        trajectory.state_at(ctx.world.baseline, p.ref_step, 0.0, res[0])
    else:
        family.evaluate_point(
            ctx.model, family.piece_of(ctx.model.bounds, chi), chi, wrap_angle(nu), 0,
            ctx.ws.family, 6,
        )  # fmt: skip
    truth = row.truth
    r_sigma = p.position_sigma0 * draws.insertion_scale
    v_sigma = p.velocity_sigma0 * draws.insertion_scale
    for k in range(3):
        truth[k] = res[0, k] + r_sigma * draws.dispersion[k]
        truth[3 + k] = res[0, 3 + k] + v_sigma * draws.dispersion[3 + k]
    schedule = ctx.world.schedule
    if schedule.shape[0] > 1:
        row.dt = schedule[1] - schedule[0]
    else:
        row.dt = family.spline_value(ctx.period, chi) / p.impulses_per_rev
    row.t = 0.0
    row.phase = 0.0
    row.chi = row.est_chi = chi
    row.nu = row.est_nu = nu
    row.dv_total = row.last_dv = 0.0
    cnt.steps = 0
    cnt.max_steps = K.max_steps
    cnt.reason = Termination.NONE
    est, cov, p0 = row.est, row.cov, K.p0
    n = est.shape[0]
    for a in range(n):
        est[a] = 0.0
        for b in range(n):
            cov[a, b] = p0[a, b] if p.navigation else 0.0
    if p.navigation:
        for k in range(6):
            est[k] = truth[k] + p.sqrt_p0 * draws.estimate_error[k]
    if p.tracking:
        _start_tracking(f, truth, draws, ctx)
    row.maneuvers = row.perilune_offset = row.tracked = 0.0
    row.nis = 0.0
    row.nees = 0.0
    _project_truth(row, ctx)
    # the first measurement set, at t = 0: an iterated update, the prior being wide (P0)
    mode = ekf.MODE_UPDATE | ekf.MODE_ITERATE
    return _filter(row, f, draws.noise, draws.estimate_error, mode, 0.0, ctx)


@numba.njit(cache=True, inline="always")
def _draw_start(g, d, n_normals):
    """A start's draws into the record d (:data:`~lunar_gym.envs.spec.RESET_DRAWS`) from the
    row's generator g, in the order and with the bits of numpy's calls that would make them: the
    two uniforms of ``start``, then ``n_normals`` normals filling ``dispersion``,
    ``estimate_error`` and ``noise`` in turn (the record's order)."""
    d.start[0] = g.random()
    d.start[1] = g.random()
    for k in range(n_normals):
        v = g.standard_normal()
        if k < 6:
            d.dispersion[k] = v
        elif k < 12:
            d.estimate_error[k - 6] = v
        else:
            d.noise[k - 12] = v


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _step_reset_part(counter, batch, R, K, ok):
    """One thread's share of a :data:`Batch`: positions of ``batch.tasks`` claimed from
    ``counter`` (:func:`_claim`) until none is left, the new episodes first (the longer work, so
    that the last rows to end are short). Position r < ``n_step`` is stepped (:func:`_step_row`);
    a new episode, position r = n_step + c, starts from ``draws[c]``, first drawn here from the
    row's generator (:func:`_draw_start`) when ``n_normals`` >= 0 (-1: drawn by the caller),
    ``ok[c]`` False when the filter's first update failed, then coasts ``coast`` intervals without
    an impulse, the orbit-determination arc (its steps not counted)."""
    p = K.params[0]
    ws = _workspace(K.model, R.S[0].est.shape[0], p.hold_slots)
    ctx = Context(p, K.ekf_params[0], K.model, K.world, K.period, ws)
    tasks, n_step, draws, coast = batch.tasks, batch.n_step, batch.draws, batch.coast
    m = tasks.shape[0]
    n_new = m - n_step
    start, end = _claim(counter, m)
    while start < m:
        for c in range(start, end):
            if c < n_new:
                r = n_step + c
                i = tasks[r]
                if batch.n_normals >= 0:
                    _draw_start(R.gens[i], draws[c], batch.n_normals)
                ok[c] = _reset_row(draws[c], R.S[i], R.C[i], R.filters[i], K, ctx)
                if coast > 0:
                    for k in range(3):
                        R.actions[i, k] = 0.0
                    for _ in range(coast):
                        _step_row(r, tasks, R, ctx)
                    R.C[i].steps = 0
            else:
                _step_row(c - n_new, tasks, R, ctx)
        _atomic_add(counter, 1, end - start)
        start, end = _claim(counter, m)


@numba.njit(cache=True, error_model="numpy")
def _started(batch, ok, R, K):
    """Score and observe every row, the new episodes (tasks[n_step:]) not ended wherever they
    start; returns the first of them whose filter update failed, or -1."""
    tasks, n_step, C = batch.tasks, batch.n_step, R.C
    for r in range(n_step, tasks.shape[0]):
        C[tasks[r]].reason = Termination.NONE
    observe(R, K)
    failed = -1
    for r in range(n_step, tasks.shape[0]):
        C[tasks[r]].reason = Termination.NONE
        if failed < 0 and not ok[r - n_step]:
            failed = tasks[r]
    return failed


@numba.njit(cache=True, error_model="numpy")
def step_reset_serial(batch, R, K):
    """:class:`StepReset` of a small batch, in this thread: one kernel call."""
    ok = np.empty(batch.tasks.shape[0] - batch.n_step, dtype=np.bool_)
    _step_reset_part(_counter(1), batch, R, K, ok)
    return _started(batch, ok, R, K)


class StepReset:
    """The step-and-reset kernel of one simulator: do what a :data:`Batch` says to the
    :data:`Rows` ``R`` with the :data:`Constants` ``K`` -- step ``tasks[:n_step]`` and start
    episodes in ``tasks[n_step:]``, all in one call, parallel for batches of more than
    :data:`BLOCK` rows -- then score and observe every row. Calling it returns the first new
    episode's row whose filter update failed, or -1 (the states of the new episodes are then
    unspecified).

    A step of a row: see ``_step_row``. A start: the control interval is the period at chi
    (``K.period``, the model's spline) over ``impulses_per_rev``; the estimate is truth +
    sqrt(p0) * error with covariance ``K.p0``, updated with the first measurement. Each row does
    what it would alone, so the results are those of stepping, then starting, in separate calls,
    whatever the batch's size.

    The kernels are held compiled for the types of the records it is made with (:func:`specialised`),
    which a simulator keeps fixed, and called without numba's per-call type dispatch: typing a
    record of record arrays costs about a millisecond (the parallel ones are compiled at their
    first use).
    """

    def __init__(self, batch, R, K):
        self._types = (batch, R, K)
        self._serial = specialised(step_reset_serial, (batch, R, K))
        self._part = self._started = None

    def __call__(self, batch, R, K) -> int:
        m = batch.tasks.shape[0]
        if m <= BLOCK:
            return self._serial(batch, R, K)
        ok = np.empty(m - batch.n_step, dtype=np.bool_)
        if self._part is None:
            self._part = specialised(_step_reset_part, (_counter(1), *self._types, ok))
            self._started = specialised(_started, (self._types[0], ok, *self._types[1:]))
        _in_parallel(self._part, m, BLOCK, (batch, R, K, ok))
        return self._started(batch, ok, R, K)


@numba.njit(cache=True, error_model="numpy")
def observe(R, K):
    """Termination, reward, the derived fields and the observation of every row.

    Termination looks at the truth (see :class:`~lunar_gym.envs.spec.Termination`); the
    observation is :data:`ObservationMap` ``K.obs_map`` over the columns of ``R.Sf``.
    """
    p = K.params[0]
    S, C, Sf, obs, done = R.S, R.C, R.Sf, R.obs, R.done
    src, ref, offset, scale, shift = K.obs_map
    for i in range(S.shape[0]):
        row, cnt = S[i], C[i]
        d = row.distance
        x, y, z = row.truth[0], row.truth[1], row.truth[2]
        if cnt.reason == Termination.NONE:
            if d > p.tube:
                cnt.reason = Termination.LEFT_TUBE
            else:
                rm = math.sqrt((x - p.moon_x) ** 2 + y * y + z * z)
                re = math.sqrt((x - p.earth_x) ** 2 + y * y + z * z)
                if rm < p.moon_radius or re < p.earth_radius:
                    cnt.reason = Termination.IMPACT
                elif (row.chi <= p.chi_lo or row.chi >= p.chi_hi) and d > p.edge_band:
                    cnt.reason = Termination.LEFT_FAMILY_RANGE
        terminated = cnt.reason != Termination.NONE
        done[i, 0] = terminated
        done[i, 1] = not terminated and cnt.steps >= cnt.max_steps
        row.reward = reward(d, row.last_dv, terminated, max(cnt.max_steps - cnt.steps, 0), p)
        row.est_nu_trig[0] = math.cos(row.est_nu)
        row.est_nu_trig[1] = math.sin(row.est_nu)
        if p.report_covariance:
            c = row.cov
            row.position_sigma = math.sqrt((c[0, 0] + c[1, 1] + c[2, 2]) / 3.0)
            row.velocity_sigma = math.sqrt((c[3, 3] + c[4, 4] + c[5, 5]) / 3.0)
        else:
            row.position_sigma = row.velocity_sigma = 0.0
        row.steps = cnt.steps
        for j in range(src.shape[0]):
            v = Sf[i, src[j]]
            if ref[j] >= 0:
                v = v - Sf[i, ref[j]]
            obs[i, j] = (v - offset[j]) / scale[j] + shift[j]


@numba.njit(cache=True)
def gather(Sf, cols, factor, out):
    """out[i, c] = factor[c] * Sf[i, cols[c]]: the ``info`` entries of every row in one block."""
    for i in range(Sf.shape[0]):
        for c in range(cols.shape[0]):
            out[i, c] = Sf[i, cols[c]] * factor[c]
