"""Design sweeps: many parameter sets x operating points, sharded over all devices.

A batch of designs is a :class:`~bcvt_jax.Params` whose float leaves carry a
leading design axis (``n_units`` is static and shared). :func:`sweep` evaluates
every design at every operating point ``(rpm, brake_torque)``: the
``designs x points`` pairs are laid out on one batch axis, cut into chunks of a
fixed size (the last one padded, so one shape compiles once per process), and
each chunk, a ``vmap`` of the model, is split over a 1-D
:class:`jax.sharding.Mesh` of all visible devices by ``jit``'s shardings.

Several processes (hosts) join one sweep through ``jax.distributed``: call
:func:`init_distributed` first, then every process runs the same sweep on the
same designs; the mesh spans the devices of all processes and each process
returns the whole result (see ``docs/CLUSTER.md``).

Designs come from a cartesian grid (:func:`grid_designs`) or a CSV file with
one column per canonical parameter name and one design per row
(:func:`read_designs`); both are validated with the rules of
:func:`~bcvt_jax.params_from_dict`.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from ._errors import RESULTS, ParameterError, SolverError, failed
from ._io import read_csv_columns
from ._model.params import (
    CURVE_NAMES,
    PARAMETER_NAMES,
    SCALAR_NAMES,
    Params,
    params_from_dict,
    suggest_name,
)
from ._model.pseudostatic import pseudostatic_speed_ratio
from ._solve.orbit import settle
from ._solve.solve import check_points, operating_point, split_options

_LINKS = ("r1", "r2", "r3", "r4")
_AXIS = "batch"
# Default chunk per device: a dynamic point costs a steady-state solve, a
# pseudo-static one microseconds (bigger chunks amortise dispatch).
_CHUNK_PER_DEVICE = {"dynamic": 32, "pseudostatic": 8192}
_MEMORY_FRACTION = 0.5  # of a device's free memory that one chunk may use


@dataclasses.dataclass(frozen=True)
class DesignGrid:
    """A batch of designs and the parameter values that tell them apart.

    Attributes:
        params: :class:`~bcvt_jax.Params` with float leaves of shape ``(n, ...)``.
        names: the varied parameter names (columns of the output table).
        values: their values, shape ``(n, len(names))``, SI units.
    """

    params: Params
    names: tuple[str, ...]
    values: np.ndarray

    @property
    def size(self) -> int:
        return int(self.values.shape[0])


@dataclasses.dataclass(frozen=True)
class SweepResult:
    """Speed ratio of every design at every operating point.

    Attributes:
        designs: the :class:`DesignGrid` swept.
        rpm, brake_torque: operating points, shape ``(m,)`` [rev/min, N m].
        speed_ratio: shape ``(n, m)``, NaN where the model failed [-].
        settled: shape ``(n, m)``, True where the ratio is a settled steady state
            (dynamic model: a stable periodic orbit of one or two crank
            revolutions, largest Floquet multiplier below 1; else the rig shows an
            unsettled response).
        model: ``"dynamic"`` or ``"pseudostatic"``.
        result: :class:`~bcvt_jax.RESULTS` of every pair, shape ``(n, m)``.
    """

    designs: DesignGrid
    rpm: np.ndarray
    brake_torque: np.ndarray
    speed_ratio: np.ndarray
    settled: np.ndarray
    model: str
    result: RESULTS

    @property
    def n_failed(self) -> int:
        return int(np.sum(~np.isfinite(self.speed_ratio)))

    def table(self) -> tuple[list[str], np.ndarray]:
        """Header and rows: design, varied parameters, rpm, brake_torque, speed_ratio,
        settled (1/0); one row per design x operating point (points vary fastest)."""
        n, m = self.speed_ratio.shape
        design = np.repeat(np.arange(n), m)
        header = ["design", *self.designs.names, "rpm", "brake_torque", "speed_ratio",
                  "settled"]
        rows = np.column_stack([
            design, self.designs.values[design], np.tile(self.rpm, n),
            np.tile(self.brake_torque, n), self.speed_ratio.reshape(-1),
            self.settled.reshape(-1),
        ])
        return header, rows


# --- designs --------------------------------------------------------------------------


def stack_params(designs: Sequence[Params]) -> Params:
    """One batched :class:`Params` from a list of designs (equal ``n_units``)."""
    if not designs:
        raise ParameterError("no designs to stack")
    units = {d.n_units for d in designs}
    if len(units) > 1:
        raise ParameterError(f"designs in one batch must share n_units, got {sorted(units)}")
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *designs)


def _check_names(names: Sequence[str], where: str) -> None:
    if not names:
        raise ParameterError(f"{where}: no parameters to vary")
    for name in names:
        if name not in PARAMETER_NAMES:
            raise ParameterError(f"{where}: unknown parameter {name!r}{suggest_name(name)}")
        if name == "n_units":
            raise ParameterError(
                f"{where}: n_units cannot vary within a sweep (it sets array shapes); "
                "run one sweep per number of units (--units N)"
            )
        if name in CURVE_NAMES:
            raise ParameterError(f"{where}: the spring curve {name!r} cannot be swept")
    twice = [n for n in names if names.count(n) > 1]
    if twice:
        raise ParameterError(f"{where}: parameter {twice[0]!r} is given twice")


def _validate_rows(base: Params, names: tuple[str, ...], values: np.ndarray, where: str,
                   row_label) -> None:
    """Validate every design with :func:`params_from_dict`, economically.

    ``validate`` checks each scalar on its own and the link lengths together,
    so each distinct non-link value and each distinct set of link lengths is
    checked once. ``row_label(i)`` names the offending design.
    """
    link_cols = [j for j, n in enumerate(names) if n in _LINKS]
    other_cols = [j for j, n in enumerate(names) if n not in _LINKS]
    seen: set[tuple] = set()
    for i, row in enumerate(values):
        changes = [{names[j]: float(row[j])} for j in other_cols]
        if link_cols:
            changes.append({names[j]: float(row[j]) for j in link_cols})
        for change in changes:
            key = tuple(change.items())
            if key in seen:
                continue
            try:
                params_from_dict(change, base)
            except ParameterError as e:
                raise type(e)(f"{where}: {row_label(i)}: {e}") from None
            seen.add(key)


def _design_batch(base: Params, names: tuple[str, ...], values: np.ndarray) -> Params:
    n = values.shape[0]
    fields = {name: np.full(n, float(getattr(base, name))) for name in SCALAR_NAMES}
    fields.update({name: values[:, j].astype(float) for j, name in enumerate(names)})
    for name in CURVE_NAMES:
        curve = getattr(base, name)
        if curve is not None:
            fields[name] = np.broadcast_to(np.asarray(curve), (n, *np.shape(curve))).copy()
    return dataclasses.replace(base, **fields)


def grid_designs(axes: Mapping[str, Sequence[float]], base: Params | None = None) -> DesignGrid:
    """Cartesian grid of designs: every combination of the values in ``axes``
    (``{"r2": [...], "k_spring": [...]}``, the last name varying fastest); the
    other parameters from ``base`` (seed defaults if ``None``)."""
    base = Params() if base is None else base
    names = tuple(axes)
    _check_names(names, "--grid")
    for name, vals in axes.items():
        if len(vals) == 0:
            raise ParameterError(f"--grid {name}: no values")
    values = np.array(list(itertools.product(*[np.asarray(v, float) for v in axes.values()])))

    def label(i):
        return "design " + ", ".join(f"{n} = {v:g}" for n, v in zip(names, values[i]))

    _validate_rows(base, names, values, "--grid", label)
    return DesignGrid(_design_batch(base, names, values), names, values)


def read_designs(path, base: Params | None = None) -> DesignGrid:
    """Designs from a CSV file: a header of canonical parameter names, then one
    design per row (SI units); unlisted parameters from ``base``."""
    base = Params() if base is None else base
    name = Path(path).name
    cols = read_csv_columns(path, ())
    names = tuple(cols)
    _check_names(names, name)
    values = np.column_stack([cols[n] for n in names])
    _validate_rows(base, names, values, name, lambda i: f"row {i + 2}")
    return DesignGrid(_design_batch(base, names, values), names, values)


# --- the sharded evaluation -------------------------------------------------------------


def _pseudostatic(p: Params, rpm, brake_torque):
    """(speed ratio, settled, result) without inertia: the ratio does not depend on ``rpm``."""
    del rpm
    r = pseudostatic_speed_ratio(p, brake_torque)
    ok = jnp.isfinite(r)
    return r, ok, RESULTS.where(ok, RESULTS.successful, RESULTS.not_crank_rocker)


def _dynamic(p: Params, rpm, brake_torque, **opts):
    """(speed ratio, settled, result) on the periodic orbit, as ``steady_speed_ratio``,
    but a failed solve gives NaN for that point alone instead of stopping the sweep."""
    drive_opts, o = split_options(opts)
    orb, _, r, result = settle(*operating_point(p, rpm, brake_torque, drive_opts), o)
    bad = failed(result)
    return jnp.where(bad, jnp.nan, r), ~bad & (orb.period > 0), result


def _model_fn(model: str, opts: tuple):
    if model == "pseudostatic":
        if opts:
            raise ParameterError(f"the pseudo-static model takes no options, got {dict(opts)}")
        return _pseudostatic
    if model == "dynamic":
        return functools.partial(_dynamic, **dict(opts))
    raise ParameterError(f"unknown model {model!r} (use 'dynamic' or 'pseudostatic')")


@functools.lru_cache(maxsize=32)
def _sharded(model: str, opts: tuple, mesh: Mesh):
    """The jitted, vmapped model with its batch axis split over ``mesh``.

    Built once per model/options/mesh, so that jit's cache sees the same
    function and compiles each shape once. XLA's SPMD partitioner splits the
    batch; the batched solver loops then agree on their stopping test across
    devices at each step (one small all-reduce). ``jax.shard_map`` would
    avoid that, but lineax's linear solves inside diffrax's implicit solver
    fail under its manual mesh (patrick-kidger/lineax#185).
    """
    batch = NamedSharding(mesh, P(_AXIS))
    return jax.jit(jax.vmap(_model_fn(model, opts)), in_shardings=batch, out_shardings=batch)


def device_mesh(devices: Sequence | None = None) -> Mesh:
    """A 1-D mesh named ``"batch"`` over ``devices`` (default: every device of
    every process, ``jax.devices()``)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.array(devices), (_AXIS,))


def _device_budget(mesh: Mesh) -> float | None:
    """Bytes one chunk may use on the most crowded local device (None: unknown)."""
    free = []
    for d in mesh.devices.flat:
        if d.process_index != jax.process_index():
            continue
        stats = d.memory_stats() if hasattr(d, "memory_stats") else None
        if stats and "bytes_limit" in stats:
            free.append(stats["bytes_limit"] - stats.get("bytes_in_use", 0))
    if not free:  # host devices share the machine's memory
        try:
            host = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")
        except (ValueError, OSError, AttributeError):
            return None
        free = [host / max(1, len(jax.local_devices()))]
    return _MEMORY_FRACTION * min(free)


def _arg_specs(template: Params, size: int, sharding) -> tuple:
    def spec(x):
        x = np.asarray(x)
        return jax.ShapeDtypeStruct((size, *x.shape[1:]), x.dtype, sharding=sharding)

    scalar = jax.ShapeDtypeStruct((size,), np.dtype(float), sharding=sharding)
    return jax.tree_util.tree_map(spec, template), scalar, scalar


def chunk_plan(fn, template: Params, n_total: int, mesh: Mesh, model: str,
               chunk_size: int | None = None) -> int:
    """Chunk size (a multiple of the device count) for ``n_total`` pairs.

    ``chunk_size`` if given (rounded up to a multiple of the device count);
    otherwise the fewest chunks of at most ``_CHUNK_PER_DEVICE[model]`` pairs
    per device, evened out so that padding stays below one pair per device
    and chunk, then shrunk until the compiled chunk's per-device memory
    (arguments, outputs and temporaries, from XLA's memory analysis) fits
    half the free memory.
    """
    n_dev = mesh.devices.size
    if chunk_size is not None:
        if chunk_size < 1:
            raise ParameterError(f"chunk size must be at least 1, got {chunk_size}")
        return n_dev * math.ceil(chunk_size / n_dev)
    n_chunks = math.ceil(n_total / (n_dev * _CHUNK_PER_DEVICE[model]))
    per_dev = math.ceil(n_total / (n_chunks * n_dev))
    budget = _device_budget(mesh)
    sharding = NamedSharding(mesh, P(_AXIS))
    while budget is not None and per_dev > 1:
        mem = fn.lower(*_arg_specs(template, per_dev * n_dev, sharding)).compile()
        stats = mem.memory_analysis()
        if stats is None:
            break
        need = (stats.argument_size_in_bytes + stats.output_size_in_bytes
                + stats.temp_size_in_bytes)
        if need <= budget:
            break
        per_dev = max(1, int(per_dev * budget / need))
    return per_dev * n_dev


def _global_array(host: np.ndarray, sharding) -> jax.Array:
    """A global array from the same host data on every process."""
    return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])


def _to_host(x: jax.Array) -> np.ndarray:
    if jax.process_count() == 1:
        return np.asarray(x)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(x, tiled=True))


def sweep(
    designs: DesignGrid | Params,
    rpm,
    brake_torque,
    *,
    model: str = "dynamic",
    chunk_size: int | None = None,
    devices: Sequence | None = None,
    progress: bool = False,
    **opts,
) -> SweepResult:
    """Speed ratio of every design at every operating point, sharded over devices.

    Args:
        designs: a :class:`DesignGrid`, or a batched :class:`Params` (float
            leaves with a leading design axis).
        rpm, brake_torque: operating points [rev/min, N m], broadcast together
            to shape ``(m,)``; ``rpm`` is ignored by the pseudo-static model.
        model: ``"dynamic"`` (steady-state orbit, ``steady_speed_ratio``) or
            ``"pseudostatic"``.
        chunk_size: design x point pairs per compiled call (default: memory-aware,
            see :func:`chunk_plan`); the last chunk is padded to the same shape.
        devices: devices of the mesh (default ``jax.devices()``, all processes).
        progress: show a progress bar (process 0 only).
        **opts: options of the dynamic model (``rtol``, ``warmup_cycles``, ...).

    Returns:
        :class:`SweepResult` with ``speed_ratio`` of shape ``(n, m)``.
    """
    if isinstance(designs, Params):
        n = int(np.shape(designs.r1)[0]) if np.ndim(designs.r1) else 0
        if n == 0:
            raise ParameterError("designs must be a batched Params (leading design axis)")
        designs = DesignGrid(designs, (), np.zeros((n, 0)))
    rpm, brake = (np.asarray(a, float).reshape(-1) for a in np.broadcast_arrays(rpm, brake_torque))
    m, n = rpm.size, designs.size
    if m == 0:
        raise ParameterError("no operating points to sweep")
    if model == "dynamic":
        check_points(rpm, brake)
    elif np.any(~(brake >= 0)):
        raise ParameterError("brake torque must be >= 0 N m and finite")
    key = tuple(sorted(opts.items()))
    mesh = device_mesh(devices)
    fn = _sharded(model, key, mesh)
    host_params = jax.tree_util.tree_map(np.asarray, designs.params)
    total = n * m
    size = chunk_plan(fn, host_params, total, mesh, model, chunk_size)
    sharding = NamedSharding(mesh, P(_AXIS))
    ratio, settled, code = np.empty(total), np.empty(total, bool), np.empty(total, np.int32)

    def launch(start):
        idx = np.minimum(np.arange(start, start + size), total - 1)  # pad with the last pair
        d, j = idx // m, idx % m
        args = (jax.tree_util.tree_map(lambda x: x[d], host_params), rpm[j], brake[j])
        return start, fn(*jax.tree_util.tree_map(lambda a: _global_array(a, sharding), args))

    starts = range(0, total, size)
    bar = _progress_bar(total, model, enabled=progress and jax.process_index() == 0)
    try:
        pending = launch(starts[0])
        for nxt in itertools.chain(starts[1:], [None]):
            ahead = launch(nxt) if nxt is not None else None  # overlaps the gather below
            start, res = pending
            stop = min(start + size, total)
            ratio[start:stop], settled[start:stop], code[start:stop] = (
                _to_host(x)[: stop - start] for x in jax.tree.leaves(res))
            bar.update(stop - start)
            pending = ahead
    except (jax.errors.JaxRuntimeError, eqx.EquinoxRuntimeError) as e:
        cause = str(e).strip().splitlines()[0][:200]
        raise SolverError(
            f"the {model} sweep stopped at a runtime check of the solver ({cause}); set "
            "EQX_ON_ERROR=nan to get NaN for the failing points instead"
        ) from None
    finally:
        bar.close()
    settled &= np.isfinite(ratio)
    result = jax.tree.unflatten(jax.tree.structure(RESULTS.successful), [code.reshape(n, m)])
    return SweepResult(designs, rpm, brake, ratio.reshape(n, m), settled.reshape(n, m), model,
                       result)


def _progress_bar(total: int, model: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=f"sweep ({model})", unit="pt", disable=not enabled,
                mininterval=1.0)


def init_distributed(coordinator: str | None = None, num_processes: int | None = None,
                     process_id: int | None = None) -> None:
    """Join a multi-process sweep (``jax.distributed.initialize``), before any JAX work.

    With no arguments JAX detects the cluster (SLURM, Open MPI, ...) or reads
    ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES`` and ``JAX_PROCESS_ID``.
    """
    num_processes = num_processes or _env_int("JAX_NUM_PROCESSES")
    process_id = process_id if process_id is not None else _env_int("JAX_PROCESS_ID")
    try:
        jax.distributed.initialize(coordinator, num_processes, process_id)
    except (ValueError, RuntimeError) as e:
        raise ParameterError(f"cannot join the distributed sweep: {e}") from None


def _env_int(name: str) -> int | None:
    v = os.environ.get(name)
    if v is None:
        return None
    try:
        return int(v)
    except ValueError:
        raise ParameterError(f"environment variable {name} must be a whole number, got {v!r}") \
            from None

