"""Per-aircraft GNSS errors, applied consistently to every observer (shared by the
per-aircraft threat models: ``gauss_markov``, ``dropout``, ``spoofing``, ``heading``,
``policy_gradient``).

An aircraft's GNSS error belongs to that aircraft. With ``e_j`` aircraft ``j``'s position
error (east, north), ``u_j`` its velocity error and ``dpsi_j`` its heading error, every
observer ``i`` receives ``j``'s Remote ID position ``p_j + e_j`` and measures it from its own
estimate ``p_i + e_i``, so the relative position it sees is

    rel_ij = (p_j + e_j) - (p_i + e_i) = rel~_ij + e_j - e_i,

and ``j``'s broadcast velocity (what every observer sees in its slot) is the same vector as
``j``'s own navigation velocity (its own row): ``v_j d(psi_j + dpsi_j) + u_j``. The aircraft
in each slot comes from :attr:`StageContext.intruder_ids`; the per-aircraft state is
``(B, N, ...)`` indexed by flight slot. Errors are added to the rows the stage receives (the
output of inner stages), so per-aircraft models compose.

:class:`AircraftErrorStage` holds what the models share: the intensity ``R``, the bounds,
the once-per-step state advance (a stage may be called again at the same step, e.g. by a
partial reset, without advancing), and the stream of random numbers keyed by
``(episode, stage, aircraft, axis, step)``.

**In the sensing pass.** Every model whose errors do not depend on the rows
(:meth:`AircraftErrorStage.runs_in_pass`) has a kernel form,
:class:`~uas_sep_env.simulator.sensing_threat.AircraftThreat`: given to the simulator first in its
stack (``BatchedAirspace(stages=StagePlan([...]))``, or an env's ``stages=[...]``), the plan
picks it up, and before each sensing pass the simulator asks it for that pass's errors: the
stage restarts the rows the pass restarts (reset, partial reset, vector autoreset), advances
the other rows' state once to the new step, and hands the pass the per-aircraft record
(:class:`~uas_sep_env.simulator.aircraft_kernel.AircraftErrors`), which the kernel applies as it writes
each pair. By default the stage's own torch methods compute that record (before the pass,
on the truth); a model whose advance is costly overrides :meth:`AircraftErrorStage._pass_kernel`
with one call of its compiled advance in :mod:`uas_sep_env.simulator.aircraft_kernel`. The torch methods
(:meth:`~AircraftErrorStage._restart`, ``_advance``, ``errors``, :func:`apply_aircraft_errors`)
stay the reference the tests compare against.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
import torch

from uas_sep_env.bounds import PAPER_BOUNDS, GNSSBounds
from uas_sep_env.filters.params import Parameter, check_parameter, parameter_max
from uas_sep_env.layout import ObservationLayout
from uas_sep_env.rng import combine, normal, uniform
from uas_sep_env.simulator import aircraft_kernel
from uas_sep_env.simulator.aircraft_kernel import AircraftErrors
from uas_sep_env.simulator.sensing_threat import AircraftThreat

from ..base import ObservationStage
from ..context import StageContext, Truth

__all__ = ["AircraftErrorStage", "PassState", "apply_aircraft_errors", "row_value", "row_array", "clip_norm",
           "wrap_angle", "check_physical"]


def check_physical(value: Any, name: str, low: float, high: float, unit: str,
                   low_open: bool = False) -> float:
    """A finite number in ``[low, high]`` (``(low, high]``) in physical units."""
    from uas_sep_env.validation import check_number

    return check_number(value, name, low, high, unit, low_open=low_open)


def row_value(value: Parameter, ctx: StageContext, trailing: int = 1) -> Parameter:
    """A number or per-row ``(B,)`` tensor shaped ``(B, 1, ...)`` (``trailing`` ones) for
    per-aircraft ``(B, N, ...)`` arithmetic."""
    if not isinstance(value, torch.Tensor):
        return value
    value = value.to(device=ctx.device, dtype=ctx.observation.dtype)
    if value.ndim == 0:
        return value
    return value.expand(ctx.batch).reshape(ctx.batch, *([1] * trailing))


def row_array(value: Parameter, scale: float, rows: int, dtype: torch.dtype) -> np.ndarray:
    """``(rows,)`` ``value * scale`` (a number or per-row ``(B,)`` tensor) rounded to ``dtype``
    as the torch reference rounds it (a tensor times a number in ``dtype``; a number times a
    number in float64, rounded when it meets a ``dtype`` tensor)."""
    if isinstance(value, torch.Tensor):
        product = value.to(dtype=dtype) * scale
        return np.ascontiguousarray(product.expand(rows).numpy())
    return np.full(rows, value * scale, dtype=_NUMPY_DTYPES[dtype])


_NUMPY_DTYPES = {torch.float32: np.dtype(np.float32), torch.float64: np.dtype(np.float64)}

COMPILED_SHOWN_LIMIT = 1024
"""Up to how many aircraft a pass's shown velocities are computed by the compiled scalar
function (~55 ns an aircraft on this project's CPU), beyond it by torch's vectorised one
(~22 ns an aircraft after ~50 us of fixed cost; measured at 300, 3,000 and 16,000 aircraft)."""


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Angles wrapped to ``[-pi, pi)``."""
    return torch.remainder(angle + math.pi, 2.0 * math.pi) - math.pi


def clip_norm(vector: torch.Tensor, limit: Parameter) -> torch.Tensor:
    """``(..., 2)`` vectors scaled down to a norm of at most ``limit`` (``(...)``-broadcastable)."""
    norm = torch.linalg.vector_norm(vector, dim=-1, keepdim=True)
    lim = limit.unsqueeze(-1) if isinstance(limit, torch.Tensor) and limit.ndim > 0 else limit
    scale = torch.where(norm > lim, lim / norm.clamp_min(1e-12), torch.ones_like(norm))
    return vector * scale


def shown_velocity(speed: torch.Tensor, heading: torch.Tensor, heading_error: torch.Tensor | None = None,
                   speed_error: torch.Tensor | None = None, velocity_error: torch.Tensor | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """The speed and heading an aircraft shows (elementwise, shapes ``(...)``, ``velocity_error``
    ``(..., 2)``): its heading turned by ``heading_error`` (rad, wrapped), its speed changed by
    ``speed_error`` (m/s), then ``velocity_error`` (m/s) added to its velocity vector.

    Trigonometry in float64, rounded back: CPU kernels of sin/cos/atan2 differ in the last bit
    between their vectorised body and scalar tail, so a float32 result would depend on how many
    values a batch holds (single env != vector env row)."""
    dtype = speed.dtype
    speed, heading = speed.double(), heading.double()
    if heading_error is not None:
        heading = wrap_angle(heading + heading_error.double())
    if speed_error is not None:
        speed = speed + speed_error.double()
    if velocity_error is not None:
        u = velocity_error.double()
        east = speed * torch.cos(heading) + u[..., 0]
        north = speed * torch.sin(heading) + u[..., 1]
        speed = torch.hypot(east, north)
        heading = torch.atan2(north, east)
    return speed.to(dtype), heading.to(dtype).clamp(-math.pi, math.pi)


def apply_aircraft_errors(ctx: StageContext, position_error: torch.Tensor | None = None,
                          velocity_error: torch.Tensor | None = None,
                          heading_error: torch.Tensor | None = None,
                          speed_error: torch.Tensor | None = None) -> torch.Tensor:
    """New rows ``(B, N, F)`` with per-aircraft errors applied consistently (module
    docstring). Differentiable in the errors (the policy-gradient attack needs it).

    Args:
        ctx: The stage context (``intruder_ids`` required).
        position_error: ``(B, N, 2)`` ``e`` (m), per flight slot.
        velocity_error: ``(B, N, 2)`` ``u`` (m/s) added to each aircraft's velocity vector.
        heading_error: ``(B, N)`` ``dpsi`` (rad) rotating each aircraft's velocity.
        speed_error: ``(B, N)`` (m/s) added to each aircraft's ground speed.

    Slot validity and order, empty slots and inactive rows (zeros) are kept; headings stay
    in ``[-pi, pi]``.
    """
    ids = ctx.require_ids("a per-aircraft threat model")
    layout, pairs = ctx.layout, ctx.pairs()
    b, n, f = ctx.observation.shape
    k = layout.num_intruders
    out = ctx.observation.reshape(b * n, f).clone()
    row, slot = pairs.row, pairs.slot
    intruder = ids.reshape(b * n, k)[row, slot].to(torch.long)
    observer = row - pairs.group * n
    j_flat = pairs.group * n + intruder                    # flat index of the intruder aircraft
    base = layout.own_size + slot * layout.intruder_size
    active = ctx.active.reshape(-1)

    def column(name: str) -> torch.Tensor:
        return base + layout.intruder_index(name)

    if position_error is not None:
        e = position_error.reshape(b * n, 2)
        own_e = e.index_select(0, pairs.group * n + observer)
        other_e = e.index_select(0, j_flat)
        delta = other_e - own_e
        out = out.index_put((row, column("rel_east")), out[row, column("rel_east")] + delta[:, 0])
        out = out.index_put((row, column("rel_north")), out[row, column("rel_north")] + delta[:, 1])
    if velocity_error is None and heading_error is None and speed_error is None:
        return out.reshape(b, n, f)

    def perturb(speed: torch.Tensor, heading: torch.Tensor, index: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        def pick(error: torch.Tensor | None, width: int = 1) -> torch.Tensor | None:
            if error is None:
                return None
            flat = error.reshape(-1, width) if width > 1 else error.reshape(-1)
            return flat.index_select(0, index)

        return shown_velocity(speed, heading, pick(heading_error), pick(speed_error), pick(velocity_error, 2))

    # Intruder slots: j's broadcast velocity.
    s, h = perturb(out[row, column("speed")], out[row, column("heading")], j_flat)
    out = out.index_put((row, column("speed")), s)
    out = out.index_put((row, column("heading")), h)
    # Own rows (active only): the aircraft's own navigation velocity, the same vector.
    flying = active.nonzero().squeeze(-1)
    cs, ch = layout.own_index("speed"), layout.own_index("heading")
    s, h = perturb(out[flying, cs], out[flying, ch], flying)
    out = out.index_put((flying, torch.full_like(flying, cs)), s)
    out = out.index_put((flying, torch.full_like(flying, ch)), h)
    return out.reshape(b, n, f)


class PassState:
    """What a per-aircraft model keeps for the sensing pass, as NumPy arrays of ``B`` rows of
    ``N`` slots: ``last_step`` ``(B,)`` the step the state describes, ``started`` ``(B,)``
    rows restarted at least once, ``arrays`` the model's state by the names of its tensors
    (which are views of them), ``scratch`` what else its advance keeps, ``errors``, the
    record the pass applies (reused every pass), and ``truth``, the simulator's ``(position
    (B, N, 2), speed, heading, active)`` at the pass's step (set before each call of the
    model's kernel)."""

    def __init__(self, rows: int, aircraft: int, dtype: np.dtype, shows_velocity: bool,
                 shifts_position: bool = True) -> None:
        self.last_step = np.zeros(rows, np.int64)
        self.started = np.zeros(rows, bool)
        self.every_row = np.ones(rows, bool)
        self.truth: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        # velocity errors a compiled advance leaves for show_pending
        self.pending = (np.zeros((rows, aircraft, 2), dtype), np.zeros((rows, aircraft), bool))
        self.arrays: dict[str, np.ndarray] = {}  # the model's state, by its tensors' names
        self.scratch: dict[str, np.ndarray] = {}  # what a compiled advance keeps besides (draws, caches)
        self.errors = AircraftErrors(np.zeros((rows, aircraft, 2), dtype), np.zeros((rows, aircraft), dtype),
                                     np.zeros((rows, aircraft), dtype), shifts_position, shows_velocity)

    def show_pending(self) -> None:
        """The shown velocity of the aircraft a compiled advance left in :attr:`pending`, into
        :attr:`errors`: by the compiled :func:`~uas_sep_env.simulator.aircraft_kernel.shown_velocity`
        for up to :data:`COMPILED_SHOWN_LIMIT` aircraft (a dropout's outages, a spoofer's
        walks), else by the reference's vectorised torch function (:func:`shown_velocity`;
        e.g. every aircraft under a Gauss-Markov velocity error). Both take float64
        trigonometry, each within one float64 ulp (module docstring of
        :mod:`~uas_sep_env.simulator.aircraft_kernel`)."""
        needs = self.pending[1].reshape(-1)
        index = np.flatnonzero(needs)
        if index.size == 0:
            return
        assert self.truth is not None
        speed, heading = (x.reshape(-1) for x in self.truth[1:3])
        error = self.pending[0].reshape(-1, 2)
        out_speed, out_heading = self.errors.speed_mps.reshape(-1), self.errors.heading_rad.reshape(-1)
        if index.size <= COMPILED_SHOWN_LIMIT:
            aircraft_kernel.show_flat(index, speed, heading, error, out_speed, out_heading)
        else:
            picked = torch.from_numpy(index)
            shown_speed, shown_heading = shown_velocity(
                torch.from_numpy(speed).index_select(0, picked), torch.from_numpy(heading).index_select(0, picked),
                velocity_error=torch.from_numpy(error).index_select(0, picked))
            out_speed[index], out_heading[index] = shown_speed.numpy(), shown_heading.numpy()
        needs[index] = False


class AircraftErrorStage(ObservationStage):
    """Base of the per-aircraft threat models (module docstring).

    Subclasses implement :meth:`_restart` (fresh state of the reset rows, from the truth at
    the episode's first step), :meth:`_advance` (the state one or more seconds later, for the
    rows that moved on) and :meth:`errors` (the current errors, keyword arguments of
    :func:`apply_aircraft_errors`).

    Args:
        R: Intensity in [0, 1], number or per-row ``(B,)`` tensor; every model's bound is
            proportional to it and ``R = 0`` is the identity.
        bounds: ``kappa`` (per aircraft and quantity).
        layout, seed: As for every stage.
    """

    role = "threat"
    random = True
    needs_truth: ClassVar[bool] = True

    def __init__(self, R: Any, *, bounds: GNSSBounds = PAPER_BOUNDS, layout: ObservationLayout | None = None,
                 seed: int | None = None) -> None:
        super().__init__(layout, seed)
        self.R = check_parameter(R, "R", "unit")
        self.bounds = GNSSBounds.coerce(bounds)
        self.last_step: torch.Tensor | None = None  # (B,) step the state describes

    @property
    def R_max(self) -> float:
        """The largest intensity over rows (the declared bounds use it)."""
        return parameter_max(self.R)

    # ------------------------------------------------------------------ random streams
    def key(self, ctx: StageContext) -> torch.Tensor:
        """``(B, 1)`` this stage's key of each row's episode."""
        if ctx.episode_key is None or ctx.step is None:
            raise RuntimeError(f"{type(self).__name__} draws random numbers; its context needs "
                               "episode keys and a step counter")
        return combine(ctx.episode_key, self.stream_salt).view(-1, 1)

    def aircraft(self, ctx: StageContext) -> torch.Tensor:
        """``(1, N)`` flight-slot counters."""
        return torch.arange(ctx.num_aircraft, device=ctx.device).view(1, -1)

    def draw_uniform(self, ctx: StageContext, *counters: Any, axes: int = 0) -> torch.Tensor:
        """Uniform ``[0, 1)`` per (row, aircraft[, axis]) for the given counters."""
        key, aircraft = self.key(ctx), self.aircraft(ctx)
        if axes:
            key, aircraft = key.unsqueeze(-1), aircraft.unsqueeze(-1)
            axis = torch.arange(axes, device=ctx.device).view(1, 1, axes)
            return uniform(key, aircraft, axis, *counters, dtype=ctx.observation.dtype)
        return uniform(key, aircraft, *counters, dtype=ctx.observation.dtype)

    def draw_normal(self, ctx: StageContext, *counters: Any, axes: int = 2) -> torch.Tensor:
        """Standard normal ``(B, N, axes)`` for the given counters."""
        key = self.key(ctx).unsqueeze(-1)
        aircraft = self.aircraft(ctx).unsqueeze(-1)
        axis = torch.arange(axes, device=ctx.device).view(1, 1, axes)
        return normal(key, aircraft, axis, *counters, dtype=ctx.observation.dtype)

    # ------------------------------------------------------------------ state
    def reset(self, rows: torch.Tensor, ctx: StageContext) -> None:
        step = ctx.step if ctx.step is not None else torch.zeros(ctx.batch, dtype=torch.long, device=ctx.device)
        if self.last_step is None or self.last_step.shape[0] != ctx.batch:
            self.last_step = torch.zeros(ctx.batch, dtype=torch.long, device=ctx.device)
            self._allocate(ctx)
        rows = rows.to(ctx.device)
        self.last_step = torch.where(rows, step, self.last_step)
        self._restart(rows, ctx)

    def transform(self, ctx: StageContext) -> torch.Tensor:
        self.advance(ctx)
        return apply_aircraft_errors(ctx, **self.errors(ctx))

    def advance(self, ctx: StageContext) -> None:
        """Advance the state once to ``ctx.step`` (the rows of ``ctx.rows``; a row already
        there stays), starting it first if no reset did."""
        if self.last_step is None:  # used without a reset (e.g. a foreign driver): start now
            self.reset(torch.ones(ctx.batch, dtype=torch.bool, device=ctx.device), ctx)
        assert self.last_step is not None
        step = ctx.step if ctx.step is not None else self.last_step
        moving = step > self.last_step
        if ctx.rows is not None:
            moving = moving & ctx.rows.to(ctx.device)
        if bool(moving.any()):
            self._advance(moving, (step - self.last_step).to(ctx.observation.dtype), ctx)
            self.last_step = torch.where(moving, step, self.last_step)

    def _allocate(self, ctx: StageContext) -> None:
        """Create the ``(B, N, ...)`` state tensors (called when the batch size changes)."""

    def _restart(self, rows: torch.Tensor, ctx: StageContext) -> None:
        raise NotImplementedError

    def _advance(self, rows: torch.Tensor, dt_s: torch.Tensor, ctx: StageContext) -> None:
        """Advance the state of ``rows`` by ``dt_s`` seconds (``(B,)``) to ``ctx.step``."""

    def errors(self, ctx: StageContext) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    # ------------------------------------------------------------------ in the sensing pass
    def sensing_threat(self, num_rows: int, dtype: torch.dtype) -> AircraftThreat | None:
        """This model's kernel form (module docstring) for ``num_rows`` rows in ``dtype``;
        ``None`` where it has none (errors that read the rows, numba missing, or an intensity
        that requires a gradient or lives off the CPU: then it runs in torch after the pass)."""
        R = self.R
        if (not aircraft_kernel.AVAILABLE or not self.runs_in_pass()
                or (isinstance(R, torch.Tensor) and (R.requires_grad or R.device.type != "cpu"))):
            return None
        np_dtype = torch.empty(0, dtype=dtype).numpy().dtype
        form = self.__dict__.get("_form")
        if form is None or form.num_rows != num_rows or form.dtype != np_dtype:
            form = self._form = AircraftThreat(self, num_rows, np_dtype, self._pass_errors)
        return form

    def runs_in_pass(self) -> bool:
        """Whether this model, with its settings, can give the pass its errors before the pass:
        its ``_restart`` / ``_advance`` / ``errors`` read the truth, the step and the keys, not
        the rows (before the pass their context has rows of no columns, so a read fails loudly);
        a model that reads ``ctx.pairs()`` or ``ctx.observation`` returns ``False``."""
        return True

    def _pass_errors(self, airspace: Any, index: np.ndarray | None, restarting: bool) -> AircraftErrors:
        """The pass's record for the batch rows ``index`` of ``airspace`` (see
        :class:`~uas_sep_env.simulator.sensing_threat.AircraftThreat`)."""
        b, n = airspace.num_envs, airspace.n_flights
        state = self.__dict__.get("_pass")
        if state is None or state.errors.speed_mps.shape != (b, n):
            dtype = torch.empty(0, dtype=airspace.dtype).numpy().dtype
            state = self._pass = self._pass_allocate(b, n, dtype)
        rows = state.every_row if index is None else np.isin(np.arange(b), index)
        restart = rows.copy() if restarting else rows & ~state.started
        step = airspace.time_s.numpy().astype(np.int64)
        moving = rows & ~restart & (step > state.last_step)
        if restart.any() or moving.any() or index is None:
            ctx = _pass_context(airspace, self.layout)
            state.truth = (airspace.position_m.numpy(), airspace.speed_mps.numpy(), airspace.heading_rad.numpy(),
                           airspace.active.numpy())
            self._pass_kernel(ctx, state, restart, moving, step)
            state.started |= restart
        out = state.errors
        if index is None:
            return out
        return AircraftErrors(out.position_error_m[index], out.speed_mps[index], out.heading_rad[index],
                              out.shifts_position, out.shows_velocity)

    def _pass_allocate(self, rows: int, aircraft: int, dtype: np.dtype) -> PassState:
        """The pass state of ``rows`` x ``aircraft`` slots (a model with a compiled advance
        makes its state tensors views of its arrays)."""
        return PassState(rows, aircraft, dtype, shows_velocity=True)

    def _restart_into(self, ctx: StageContext, state: PassState, restart: np.ndarray) -> None:
        """Restart the rows ``restart`` by the reference (:meth:`reset`: its draws, in torch; rare)
        and mirror its state tensors (:meth:`_pass_views`) into ``state.arrays``, which a
        compiled advance then moves on."""
        if not restart.any():
            return
        self.reset(torch.from_numpy(restart), ctx)
        for name in state.arrays:
            np.copyto(state.arrays[name], getattr(self, name).numpy())
        self._pass_views(state)

    def _pass_views(self, state: PassState) -> None:
        """Make the state tensors views of the pass's arrays of the same names (after they are
        made, and after a copy: a copied tensor does not share its array's memory)."""
        for name in state.arrays:
            if getattr(self, name, None) is not None:
                setattr(self, name, torch.from_numpy(state.arrays[name]))

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if state.get("_pass") is not None:
            self._pass_views(state["_pass"])

    def _pass_kernel(self, ctx: StageContext, state: PassState, restart: np.ndarray, moving: np.ndarray,
                     step: np.ndarray) -> None:
        """Restart the rows ``restart``, advance the rows ``moving`` to ``step`` (``(B,)``
        bool / int64) and write every row's errors into ``state.errors``. This default runs
        the torch reference (:meth:`reset`, :meth:`advance`, :meth:`errors`, per-aircraft
        :func:`shown_velocity`); a model overrides it with one call of its compiled advance."""
        if restart.any():
            self.reset(torch.from_numpy(restart), ctx)
        ctx.rows = torch.from_numpy(restart | moving)
        self.advance(ctx)
        errors = self.errors(ctx)
        out = state.errors
        position = errors.get("position_error")
        if position is not None:
            out.position_error_m[...] = position.detach().numpy()
        velocity = {k: errors.get(k) for k in ("heading_error", "speed_error", "velocity_error")}
        moved = any(v is not None for v in velocity.values())
        if moved:
            truth = ctx.require_truth("a per-aircraft threat model")
            speed, heading = shown_velocity(truth.speed_mps, truth.heading_rad, *velocity.values())
            out.speed_mps[...], out.heading_rad[...] = speed.numpy(), heading.numpy()
        state.errors = out._replace(shifts_position=position is not None, shows_velocity=moved)

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def masked(rows: torch.Tensor, new: torch.Tensor, old: torch.Tensor) -> torch.Tensor:
        """``new`` in ``rows`` (``(B,)``), ``old`` elsewhere."""
        return torch.where(rows.view(-1, *([1] * (new.ndim - 1))), new, old)

    @staticmethod
    def zone_intensity(ctx: StageContext) -> torch.Tensor | None:
        """``(B, N)`` zone intensity at the true positions, ``None`` without zones."""
        if ctx.zones is None:
            return None
        truth = ctx.require_truth("a zone-aware threat model")
        return ctx.zones.intensity(truth.position_m.to(ctx.device, ctx.observation.dtype))


def _pass_context(airspace: Any, layout: ObservationLayout) -> StageContext:
    """The context a model's state advance reads before a pass: the truth at the pass's step,
    episode keys, zones; no rows yet (``observation`` is ``(B, N, 0)``: its shape and dtype)."""
    rows = airspace.observation.new_empty((airspace.num_envs, airspace.n_flights, 0))
    return StageContext(rows, airspace.active, layout, episode_key=airspace.episode_keys(),
                        step=lambda: airspace.time_s.to(torch.long), truth=lambda: Truth.of(airspace),
                        zones=airspace.zone_map())
