"""The plant: every vehicle's true dynamics, grouped by model so each group integrates batched."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from .mares import Mares, MaresParams
from .model import DoubleIntegrator, Environment, VehicleModel, integrate
from .quadrotor import Quadrotor, QuadrotorParams
from .spec import WorldSpec, WorldVehicle

ModelFactory = Callable[[str, WorldSpec], VehicleModel]


def _point(kind: str, spec: WorldSpec) -> VehicleModel:
    return DoubleIntegrator(
        kind,
        max_accel=spec.max_accel.get(kind, 2.0),
        input_gain=1.0 / spec.environment.inertia_scale,
    )


def _quadrotor(kind: str, spec: WorldSpec) -> VehicleModel:
    """The paper's quadrotor (Table 2); the true inertia is scaled by inertia_scale."""
    p, s = QuadrotorParams(), spec.environment.inertia_scale
    return Quadrotor(dataclasses.replace(p, ix=p.ix * s, iy=p.iy * s, iz=p.iz * s))


def _mares(kind: str, spec: WorldSpec) -> VehicleModel:
    """MARES (Tables 3-5); the true water density and inertia differ from the nominal ones
    (the paper's disturbed cases)."""
    p, env = MaresParams(), spec.environment
    s = env.inertia_scale
    return Mares(
        dataclasses.replace(
            p, rho=p.rho * env.density_scale, ixx=p.ixx * s, iyy=p.iyy * s, izz=p.izz * s
        )
    )


# model name -> factory(kind, spec) building the TRUE plant (uncertainty applied here).
MODELS: dict[str, ModelFactory] = {"point": _point, "quadrotor": _quadrotor, "mares": _mares}


class NonFiniteState(RuntimeError):
    """A vehicle's state went NaN/inf: the run must stop, naming the vehicle and the tick."""


class Group:
    """Vehicles sharing one model instance, integrated together."""

    def __init__(self, model: VehicleModel, index: np.ndarray, x: np.ndarray) -> None:
        self.model = model
        self.index = index
        self.rows: list[int] = index.tolist()  # the same, as Python ints (per-tick gathers)
        # the same again as a slice when the vehicles are consecutive (the usual case): rows
        # of a per-vehicle array are then a view, not a fancy-index copy
        first = self.rows[0] if self.rows else 0
        consecutive = self.rows == list(range(first, first + len(self.rows)))
        self.span: slice | np.ndarray = (
            slice(first, first + len(self.rows)) if consecutive else index
        )
        # the exogenous inputs of a step: wind and current are replaced every step, the
        # external force stays zero (the models only read it)
        self.env = Environment(len(self.rows))
        self.x = x


class Plant:
    """All vehicles of the world; ``x`` per group, inputs per vehicle in scenario order."""

    def __init__(self, spec: WorldSpec) -> None:
        self.spec = spec
        self.vehicles: tuple[WorldVehicle, ...] = spec.vehicles
        self.ids = [v.id for v in spec.vehicles]
        keyed: dict[tuple[str, str], list[int]] = {}
        for i, v in enumerate(spec.vehicles):
            keyed.setdefault((v.kind, v.model), []).append(i)
        self.groups: list[Group] = []
        for (kind, name), idx in keyed.items():
            if name not in MODELS:
                raise ValueError(f"unknown vehicle model {name!r}; known: {', '.join(MODELS)}")
            model = MODELS[name](kind, spec)
            pos = np.array([spec.vehicles[i].start for i in idx], float)
            x0 = model.initial_state(pos, np.zeros_like(pos))
            self.groups.append(Group(model, np.array(idx), x0))
        self._where = {int(i): (g, row) for g in self.groups for row, i in enumerate(g.index)}
        # the current state's readouts (_gather), dropped whenever a group's state changes
        self._views: dict[str, np.ndarray] = {}
        self.warm_up()

    def warm_up(self) -> None:
        """Load (or compile) the models' numba kernels now, before the clock starts: one
        throw-away sub-step of every group at its initial state (nothing is kept)."""
        for g in self.groups:
            n = len(g.index)
            integrate(
                g.model,
                g.x.copy(),
                g.model.hover_input(n),
                Environment(n),
                self.spec.physics_dt,
                self.spec.physics_dt,
            )

    @property
    def n(self) -> int:
        return len(self.vehicles)

    def input_dims(self) -> list[int]:
        dims = [0] * self.n
        for g in self.groups:
            for i in g.index:
                dims[i] = g.model.input_dim
        return dims

    def input_names(self) -> list[tuple[str, ...]]:
        """Per vehicle, the name [unit] of each input component (``u[j]`` where the model
        does not say)."""
        names: list[tuple[str, ...]] = [()] * self.n
        for g in self.groups:
            own = tuple(getattr(g.model, "input_names", ()))
            if len(own) != g.model.input_dim:
                own = tuple(f"u[{j}]" for j in range(g.model.input_dim))
            for i in g.index:
                names[i] = own
        return names

    def hover_inputs(self) -> list[np.ndarray]:
        out: list[np.ndarray] = [np.zeros(0)] * self.n
        for g in self.groups:
            for row, i in zip(g.model.hover_input(len(g.index)), g.index, strict=True):
                out[i] = row
        return out

    def step(
        self,
        inputs: list[np.ndarray],
        wind: np.ndarray,
        current: np.ndarray,
        duration: float,
        tick: int,
    ) -> None:
        """Advance every vehicle by ``duration`` with RK4 sub-steps <= physics_dt."""
        for g in self.groups:
            u = g.model.saturate(np.array([inputs[i] for i in g.rows], float))
            env = g.env
            env.wind = wind[g.span]
            env.current = current[g.span]
            x = integrate(g.model, g.x, u, env, duration, self.spec.physics_dt)
            finite = np.isfinite(x)
            if not finite.all():  # rare: then find which vehicles
                bad = ~np.all(finite, axis=1)
                who = [self.ids[i] for i in g.index[bad]]
                raise NonFiniteState(f"vehicle {', '.join(who)} state is not finite at tick {tick}")
            g.x = x
            self._views.clear()

    def _gather(self, name: str) -> np.ndarray:
        """Every vehicle's ``model.<name>(x)`` (positions, velocities, ...) as one (n, 3) array,
        computed once per state: the world reads each of them two or three times a tick
        (publish, record, metrics), and a MARES velocity is a rotation per vehicle. Read-only
        (a caller writing into it would change what the next caller reads)."""
        out = self._views.get(name)
        if out is None:
            out = np.zeros((self.n, 3))
            for g in self.groups:
                out[g.span] = getattr(g.model, name)(g.x)
            out.flags.writeable = False
            self._views[name] = out
        return out

    def positions(self) -> np.ndarray:
        return self._gather("position")

    def velocities(self) -> np.ndarray:
        return self._gather("velocity")

    def eulers(self) -> np.ndarray:
        return self._gather("euler")

    def omegas(self) -> np.ndarray:
        return self._gather("omega")

    def full_state(self, i: int) -> np.ndarray:
        """Vehicle i's state vector in its model's layout."""
        g, row = self._where[i]
        return g.x[row]

    def full_states(self) -> list[list[float]]:
        """Every vehicle's :meth:`full_state` as floats, in vehicle order (one ``tolist`` per
        model group instead of one per vehicle)."""
        out: list[list[float]] = [[] for _ in range(self.n)]
        for g in self.groups:
            for i, row in zip(g.index.tolist(), g.x.tolist(), strict=True):
                out[i] = row
        return out
