"""Run, resume and replay stored palpation sessions.

A :class:`~palpate.runs.spec.RunSpec` says everything a run needs (protocol, session
config, region, tissue, robot, probe, limits); it is stored with the session, so
``resume`` rebuilds the same run from the log alone. :func:`drive` runs a spec on a
robot (registration, then the adaptive session or the raster), the one procedure behind
``palpate session run`` and ``palpate table32``. :func:`execute` drives a stored run,
committing every sample to the :class:`~palpate.runs.store.SessionStore` before it
counts; after a crash it continues from the last committed sample: the robot is re-homed and the plane
re-registered first (the pre-crash pose is never trusted), the committed samples are
replayed into the session, and the interrupted batch goes on from its next point.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from palpate.errors import ConfigError, DataError, ProbeError, ProbeLost, RobotError, StoreError
from palpate.geometry import Shape, Workspace
from palpate.gp.factory import make_model
from palpate.gp.protocol import GridModel
from palpate.gpas.session import Session
from palpate.probe.lag import place_at_filter_centre
from palpate.probe.sensor import Sensor, TissueProbe
from palpate.robot.interface import Robot
from palpate.robot.routines import Registration, raster_scan, register_tissue_plane
from palpate.robot.safety import PalpationController, Sample, SampleSink, slide_points
from palpate.robot.sim import SimulatedRobot
from palpate.robot.urls import open_robot
from palpate.runs import protocol
from palpate.runs.hardware import open_real
from palpate.runs.palpation import adaptive_palpation
from palpate.runs.protocol import PhantomPose, physical_session_config, region_corners
from palpate.runs.spec import ProbeSpec, RobotSpec, RunSpec, TissueSpec
from palpate.runs.store import MeasurementRow, SessionStore, code_hash
from palpate.tissue.model import SigmoidTissue, Tissue

__all__ = [
    "RunSpec",
    "TissueSpec",
    "RobotSpec",
    "ProbeSpec",
    "RunOutcome",
    "physical_protocol",
    "start_run",
    "check_run",
    "execute",
    "drive",
    "physical_session_config",
    "open_world",
    "open_rig",
    "Rig",
    "replay",
    "build_tissue",
    "sample_to_row",
    "row_to_sample",
]

F64 = NDArray[np.float64]


def physical_protocol(*, seed: int = 0, noise: float | None = None, iterations: int = protocol.ITERATIONS, **changes: Any) -> RunSpec:
    """The physical protocol as a :class:`RunSpec` (:mod:`palpate.runs.protocol`), with
    ``changes`` to its fields. Unless ``session`` is given, the session is
    :func:`~palpate.runs.protocol.physical_session_config` with ``seed`` and
    ``iterations``, and its GP noise follows the tissue's measurement noise (``noise``,
    default: ``tissue.noise``)."""
    tissue = changes.get("tissue", TissueSpec())
    if isinstance(tissue, dict):
        tissue = changes["tissue"] = TissueSpec.from_dict(tissue)
    if noise is not None:
        tissue = changes["tissue"] = replace(tissue, noise=noise)
    if changes.get("session") is None:
        changes["session"] = physical_session_config(iterations=iterations, noise=tissue.noise, seed=seed)
    for name, typ in (("robot", RobotSpec), ("probe", ProbeSpec), ("phantom", PhantomPose)):
        if isinstance(changes.get(name), dict):
            changes[name] = typ.from_dict(changes[name])
    return RunSpec(**changes)


def build_tissue(spec: TissueSpec, workspace: Workspace, store: SessionStore | None = None) -> tuple[Tissue | None, Shape | None]:
    """The measurement source of a run and its true tumor (None for a recording):
    a :class:`~palpate.tissue.SigmoidTissue` around :meth:`TissueSpec.tumor`, or the
    stiffness map of an imported recording in ``store``
    (:class:`~palpate.runs.recordings.RecordedTissue`); (None, None) for an ``unknown``
    tissue (real tissue on a real arm)."""
    if spec.kind == "unknown":
        return None, None
    if spec.kind == "sigmoid":
        shape = spec.tumor(workspace)
        return SigmoidTissue(shape, workspace, noise=spec.noise, bias=spec.bias, slope=spec.slope), shape
    from palpate.runs.recordings import RecordedTissue, recording_from_store

    if store is None:
        raise ConfigError("a recording tissue needs the session store it was imported into")
    rec = recording_from_store(store, str(spec.session))
    return RecordedTissue.from_recording(rec, workspace, noise=spec.noise), None


def sample_to_row(s: Sample, *, valid: bool) -> MeasurementRow:
    """The store row of a sample (NaN readings stored as NULL)."""

    def f(x: float | None) -> float | None:
        return None if x is None or not math.isfinite(x) else float(x)

    return MeasurementRow(
        seq=int(s.seq),
        t=float(s.t),
        x=float(s.position[0]),
        y=float(s.position[1]),
        z=float(s.position[2]),
        u=float(s.uv[0]),
        v=float(s.uv[1]),
        depth=f(s.depth),
        value=f(s.value),
        raw=f(s.raw),
        deflection=f(s.deflection),
        target_u=float(s.target[0]),
        target_v=float(s.target[1]),
        iteration=int(s.meta.get("iteration", 0)),
        batch=int(s.meta.get("batch", 0)),
        waypoint=int(s.waypoint),
        valid=valid,
    )


def row_to_sample(r: MeasurementRow) -> Sample:
    """A stored row back as a :class:`~palpate.robot.Sample`."""
    pos = np.array([r.x, r.y, r.z], dtype=np.float64) if r.x is not None else np.full(3, np.nan)
    return Sample(
        seq=r.seq,
        t=r.t,
        position=pos,
        uv=np.array([r.u, r.v]),
        depth=math.nan if r.depth is None else r.depth,
        value=math.nan if r.value is None else r.value,
        deflection=math.nan if r.deflection is None else r.deflection,
        target=np.array([r.target_u if r.target_u is not None else r.u, r.target_v if r.target_v is not None else r.v]),
        waypoint=r.waypoint,
        raw=r.raw,
        meta={"iteration": r.iteration, "batch": r.batch},
    )


def start_run(store: SessionStore, spec: RunSpec, *, session_id: str | None = None) -> str:
    """Create a stored session for ``spec``; what :func:`execute` refuses before the
    robot connects (the tissue, the robot URL; the session id, by the store) is checked
    first, so a run refused for its options leaves no session in the log."""
    check_run(store, spec)
    return store.create_session(spec.protocol, spec.to_dict(), session_id=session_id)


def check_run(store: SessionStore, spec: RunSpec) -> None:
    """What :func:`start_run` checks before it stores anything: the robot URL and the
    tissue (a recording must be in ``store``)."""
    _check_robot(spec)
    build_tissue(spec.tissue, spec.workspace(), store)


def _check_robot(spec: RunSpec) -> None:
    """Refuse a robot URL no opener knows (before anything connects)."""
    scheme = spec.robot.url.split(":", 1)[0]
    if scheme not in ("sim", "dvrk"):
        raise ConfigError(f"unsupported robot {spec.robot.url!r}: expected sim://... or dvrk://ARM")


def open_world(spec: RunSpec, store: SessionStore | None = None) -> tuple[SimulatedRobot, TissueProbe, Shape | None]:
    """The simulated robot, the probe reading the simulated tissue on the phantom, and the
    true tumor (None for a recording) of ``spec``."""
    if not spec.robot.simulated:
        raise ConfigError(
            f"open_world opens the simulated robot only (got {spec.robot.url!r}); a real arm and its probe open with "
            "palpate.runs.hardware.open_rig"
        )
    tissue, shape = build_tissue(spec.tissue, spec.workspace(), store)
    if tissue is None:
        raise ConfigError("a simulated run needs a simulated tissue")
    robot = open_robot(spec.robot.url, **spec.robot.options())
    if not isinstance(robot, SimulatedRobot):
        raise ConfigError(f"{spec.robot.url!r} did not open a simulated robot")
    probe = TissueProbe(robot, spec.phantom.plane(), tissue, seed=spec.probe.seed, filter_window=spec.probe.filter_window)
    return robot, probe, shape


@dataclass
class Rig:
    """An opened robot (entered by the caller) and sensor, the true tumor (None when not
    known) and ``close`` (closes the sensor, if it was opened here)."""

    robot: Robot
    sensor: Sensor
    shape: Shape | None
    close: Callable[[], None]


def open_rig(spec: RunSpec, store: SessionStore | None = None) -> Rig:
    """The robot and sensor of ``spec``: :func:`open_world` for the simulation, or the real
    arm and the PALP probe (:func:`palpate.runs.hardware.open_real`)."""
    if spec.robot.simulated:
        robot, probe, shape = open_world(spec, store)
        return Rig(robot, probe, shape, lambda: None)
    _, shape = build_tissue(spec.tissue, spec.workspace(), store)
    real, sensor = open_real(spec)
    return Rig(real, sensor, shape, sensor.close)


@dataclass
class RunOutcome:
    """What :func:`drive` did: every sample (stored and new), the adaptive ``session``
    (None for a raster), the ``controller`` and ``registration``, and the palpation time
    ``elapsed`` (robot clock, seconds, from the probe's first lowering)."""

    samples: list[Sample]
    session: Session | None
    controller: PalpationController
    registration: Registration
    elapsed: float


def drive(
    spec: RunSpec,
    robot: Robot,
    probe: Sensor,
    *,
    sink: SampleSink | None = None,
    recorded: Sequence[Sample] = (),
    on_registered: Callable[[Registration, PalpationController], None] | None = None,
    stop_request: Callable[[], str | None] | None = None,
    region: Literal["commanded", "registered"] = "commanded",
    on_controller: Callable[[PalpationController], None] | None = None,
    on_batch: Callable[[Session, float], None] | None = None,
) -> RunOutcome:
    """Run ``spec`` on ``robot`` (entered, not yet enabled) with ``probe``.

    Enable and home the robot (the pre-crash pose is never trusted), register the tissue
    plane from the region's four corners, build the controller, then (a fresh run) lower
    the probe at the region's corner and run the adaptive session or the raster, every
    sample to ``sink`` as it is taken. ``recorded``: samples an interrupted run already
    committed; the run goes on after them. ``on_registered(registration, controller)``
    is called before the first sample. ``region``: the workspace the controller and the
    session use: the ``commanded`` one of the spec (a stored run: a resume re-registers,
    and its grid must stay the one the log was recorded on) or the ``registered`` one
    (the corners projected on the registered plane). ``stop_request`` (returns a reason or
    None) is the controller's operator stop (:class:`palpate.robot.safety.PalpationController`).
    The registration runs through a controller of its own over the expected plane (its
    checks and safe stop; ``on_controller(controller)`` is called with each controller as
    it is made, so a caller can record the safe stop of whichever faulted). A sensor
    with ``tare()`` (the PALP probe) is tared once the arm is homed, the tip in the air.
    ``on_batch(session, elapsed)`` is called after each adaptive batch with the robot
    time, seconds, since the probe was lowered.
    """
    if not robot.enable():
        raise RobotError(f"robot_state: could not enable {robot.name}")
    if not robot.home():
        raise RobotError(f"robot_state: could not home {robot.name}")
    tare = getattr(probe, "tare", None)
    if callable(tare):
        tare()
    limits = spec.limits
    pose = spec.phantom.plane()
    corners = pose.to_robot(region_corners(spec.width, spec.height), 0.0)
    guard = PalpationController(robot, probe, pose, spec.workspace(), limits, stop_request=stop_request)
    if on_controller is not None:
        on_controller(guard)
    reg = register_tissue_plane(robot, probe, corners, approach=pose.normal, state_timeout=limits.state_timeout, controller=guard)
    ws = spec.workspace() if region == "commanded" else reg.workspace(nx=spec.nx, ny=spec.ny)
    ctrl = PalpationController(robot, probe, reg.plane, ws, limits, stop_request=stop_request)
    if on_controller is not None:
        on_controller(ctrl)
    if on_registered is not None:
        on_registered(reg, ctrl)
    if not recorded:  # the probe is lowered at the region's corner
        ctrl.transit((0.0, 0.0), spec.depth)
    t_start = robot.now()
    session: Session | None = None
    if spec.protocol == "adaptive":
        session = Session(ws, spec.session, gp=_gp(spec, ws))
        out = adaptive_palpation(session, ctrl, depth=spec.depth, speed=spec.speed, spacing=spec.spacing, sink=sink, recorded=recorded,
                                 lag=spec.probe.lag,
                                 on_batch=None if on_batch is None else (lambda sess: on_batch(sess, robot.now() - t_start)))
        samples = out.samples
    else:
        new = raster_scan(ctrl, depth=spec.depth, row_spacing=spec.row_spacing, speed=spec.speed, spacing=spec.spacing,
                          sink=sink, resume_at=len(recorded))
        samples = [*recorded, *new]
    return RunOutcome(samples, session, ctrl, reg, robot.now() - t_start)


def _gp(spec: RunSpec, ws: Workspace) -> GridModel | None:
    """The GP of an adaptive run: None (the session's exact GP) or the one ``spec.gp`` asks for."""
    if spec.gp == "exact":
        return None
    sc = spec.session
    expected = int(sc.n_initial + sc.iterations * sc.batch_size * (1 + 8e-3 / spec.spacing))
    return make_model(expected, ws.grid, hyper=sc.model.hyper(), mean=sc.model.gp_mean, bounds=ws.bounds, kind=spec.gp, sample_spacing=spec.spacing)


def execute(
    store: SessionStore,
    session_id: str,
    *,
    on_commit: Callable[[int], None] | None = None,
    allow_code_change: bool = False,
    stop_request: Callable[[], str | None] | None = None,
    on_sample: Callable[[Sample], None] | None = None,
) -> Session | None:
    """Run (or resume) stored session ``session_id`` to completion on its robot.

    Every sample is committed before it counts; ``on_commit(seq)`` is called after each
    commit (the acknowledgement). Raises ``StoreError`` for a complete, locked or
    code-changed session (``allow_code_change`` overrides and records it); a robot fault
    marks the session ``interrupted`` with the reason and re-raises, and the
    controller's safe stop (hold, retract) is recorded as a ``safe_stop`` event. A log
    that cannot be written (L3) stops the run the same way (``StoreError``; the session
    is marked ``interrupted(store: ...)`` if the log still takes that much); the
    samples it could not take stay in ``store``'s buffer, and calling ``execute`` again
    with the same store (the resume) flushes them first (``on_commit`` for each), then
    goes on. ``stop_request`` (returns a reason or None) is the controller's operator
    stop (:class:`~palpate.robot.safety.PalpationController`). ``on_sample(sample)`` is
    called with every new sample after its commit (e.g. a ROS publisher,
    :class:`palpate.robot.ros_probe.RosSamplePublisher`). Returns the finished
    :class:`Session` for adaptive runs.
    """
    info = store.info(session_id)
    if info.status == "complete":
        raise StoreError(f"session {session_id} is already complete; nothing to resume")
    if info.kind not in ("adaptive", "raster"):
        raise StoreError(f"session {session_id} is a {info.kind!r} session; only adaptive and raster runs can be run")
    here = code_hash()
    with store.lock(session_id):
        if info.code_hash != here:
            if not allow_code_change:
                raise StoreError(
                    f"session {session_id} was recorded by code {info.code_hash} and this is {here}; resuming could "
                    "change its result (pass allow_code_change to go on; it is recorded)"
                )
            store.event(session_id, "code_changed", f"{info.code_hash} -> {here}")
        spec = RunSpec.from_dict(info.spec)
        if store.buffer.pending:  # samples a failed commit left in memory (L3): first
            for _, seq in store.flush(session_id):
                if on_commit is not None:
                    on_commit(seq)
        recorded = [row_to_sample(r) for r in store.rows(session_id)]
        if recorded and [s.seq for s in recorded] != list(range(len(recorded))):
            raise StoreError(f"session {session_id}: stored seqs are not contiguous from 0; the log is inconsistent")
        rig = open_rig(spec, store)
        robot, probe = rig.robot, rig.sensor
        store.set_status(session_id, "running", "resumed" if recorded else "")
        ws = spec.workspace()
        # The robot's clock starts again at each resume: stored times go on from the last
        # stored one, so ``t`` never goes backwards within a session.
        t0 = recorded[-1].t if recorded else 0.0

        def sink(s: Sample) -> None:
            ok = bool(math.isfinite(s.value) and ws.contains(s.uv[None, :], tol=0.0)[0])
            row = sample_to_row(s, valid=ok)
            if t0:
                row = replace(row, t=t0 + max(row.t, 0.0))
            store.append(session_id, row)
            if on_commit is not None:
                on_commit(s.seq)
            if on_sample is not None:
                on_sample(s)

        controller: list[PalpationController] = []

        def registered(reg: Registration, ctrl: PalpationController) -> None:
            store.set_plane(session_id, {**reg.plane.to_dict(), "residual": reg.residual, "contacts": reg.contacts.tolist()})

        try:
            with robot:
                result = drive(spec, robot, probe, sink=sink, recorded=recorded, on_registered=registered,
                               stop_request=stop_request, on_controller=controller.append).session
        except (RobotError, DataError, ProbeError) as exc:
            kind = "robot_fault" if isinstance(exc, RobotError) else "probe" if isinstance(exc, ProbeError) else "data"
            reason = str(exc) if str(exc).startswith(("robot_", "contact", "store", "probe_", "operator_")) else f"{kind}: {exc}"
            _record_safe_stop(store, session_id, controller[-1] if controller else None)
            store.set_status(session_id, "interrupted", reason)
            if isinstance(exc, ProbeLost) and reason.startswith("probe_lost"):
                _try_reconnect(store, session_id, probe)
            raise
        except StoreError as exc:  # the log cannot take a sample: stopped, nothing acknowledged
            with contextlib.suppress(StoreError):
                _record_safe_stop(store, session_id, controller[-1] if controller else None)
                store.set_status(session_id, "interrupted", f"store: {exc}")
            raise
        finally:
            rig.close()
        store.set_status(session_id, "complete")
        return result


def _try_reconnect(store: SessionStore, session_id: str, sensor: Sensor) -> None:
    """After a lost probe and the safe stop: the sensor's bounded reconnect (when it has
    one), logged as a ``probe_reconnect`` event. It moves nothing: the session stays
    interrupted, and only ``session resume`` (re-homing and re-registering) goes on."""
    reconnect = getattr(sensor, "reconnect", None)
    if not callable(reconnect):
        return
    try:
        tries = reconnect()
    except ProbeError as exc:
        store.event(session_id, "probe_reconnect", f"the probe did not come back: {exc}")
        return
    store.event(session_id, "probe_reconnect", f"the probe came back after {len(tries)} tries; resume with palpate session resume {session_id}")


def _record_safe_stop(store: SessionStore, session_id: str, controller: PalpationController | None) -> None:
    """Log what the controller's safe stop did (hold, retract) with the session."""
    stop = None if controller is None else controller.safe_stop
    if stop is not None:
        store.event(
            session_id,
            "safe_stop",
            f"{stop.kind}: hold at t={stop.t_hold:.3f} s; retract {stop.retract} ({stop.detail}); t_end={stop.t_end:.3f} s",
        )


def replay(store: SessionStore, session_id: str) -> Session:
    """Rebuild an adaptive session from its log alone (no robot): the same tells in the
    same order, so the GP equals the one the run ended with."""
    info = store.info(session_id)
    if info.kind != "adaptive":
        raise StoreError(f"session {session_id} is a {info.kind!r} session, not an adaptive one")
    spec = RunSpec.from_dict(info.spec)
    ws = spec.workspace()
    sess = Session(ws, spec.session)
    rows = store.rows(session_id)
    by_it: dict[int, list[MeasurementRow]] = {}
    for r in rows:
        by_it.setdefault(r.iteration, []).append(r)
    while not sess.done:
        plan = sess.ask()
        batch = by_it.get(plan.iteration)
        if not batch:
            break
        good = [r for r in batch if r.valid]
        if not good:
            break
        uv = np.array([[r.u, r.v] for r in batch])
        if spec.probe.lag:
            uv = place_at_filter_centre(np.array([r.t for r in batch]), uv, spec.probe.lag)
        keep = np.array([r.valid for r in batch]) & ws.contains(uv, tol=0.0)
        n_planned = len(slide_points(plan.points, spacing=spec.spacing, start=plan.start)[0])
        complete = len(batch) >= n_planned
        sess.tell(
            uv[keep],
            np.array([r.value for r, k in zip(batch, keep, strict=True) if k], dtype=np.float64),
            position=plan.points[-1],
            complete=complete,
        )
        if not complete:
            break
    return sess
