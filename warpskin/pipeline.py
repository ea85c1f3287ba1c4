"""File-to-file jobs: check paths -> load -> solve -> write -> report.

One function per job, called by the ``warpskin`` commands and (for
:func:`decompose_file`) by the batch runner on each of its items:

* :func:`decompose_file` - an animated mesh to a UsdSkel rig (SSDR, or a
  joint hierarchy with ``skeleton=True``);
* :func:`reduce_file` - a skinned asset to the same rig with at most K influences;
* :func:`compress_file` - a skinned asset to two-layer skinning.

Options come as a small dataclass (:class:`DecomposeJob`, ...) with the
command's defaults; every output path is checked before any work. In a fresh
process on Linux the load and the write run in a forked helper process
(:mod:`warpskin.helper`) while the job imports and starts Warp. OUT and
the report are written atomically, and a :class:`~warpskin.report.Report`
comes back with ``input``, ``output`` and the job's ``seconds`` set (the
solver's own seconds as ``solve_seconds``). Errors are
:class:`~warpskin.errors.WarpskinError` naming the job's fields in
backquotes; signals and flags are the command line's business.
"""

from __future__ import annotations

import contextlib
import json
import math
import time
from dataclasses import dataclass, fields, replace
from functools import partial
from pathlib import Path
from typing import Callable

from . import helper as helper_process
from .errors import InputError
from .metrics import world_report
from .report import Report
from .stderr import silenced_stderr

#: ``callback(iteration, e_rms)`` after every solver round.
ProgressCallback = Callable[[int, float], None]


@dataclass(frozen=True)
class DecomposeJob:
    """What :func:`decompose_file` does (the options of ``warpskin decompose``).

    Attributes:
        input: an animated mesh: a USD stage, or a folder / glob of OBJ/PLY/OFF
            frames; or several, the takes of one character (one rig, a
            ``clip`` variant per take, named after its file).
        output: the UsdSkel stage to write (``.usd``, ``.usda``, ``.usdc``).
        report: also write the report to this JSON file.
        bones: B (default 20); with ``skeleton`` the count to start from
            (default: chosen from the mesh size).
        skeleton: extract a joint hierarchy (Le & Deng 2014) instead of free bones.
        fixed_lengths: with ``skeleton``, bones of constant length (only rotations below the root).
        max_influences: K, the most bones per vertex.
        iterations: most solver rounds (default 100 for free bones, a bound the
            tolerance ends runs before; 40 with ``skeleton``, 30 with a given rig).
        tolerance: stop when a round lowers the squared error by less than this
            fraction (default 1e-2 for free bones, 1e-3 otherwise).
        seed: seed of the initial clustering.
        init_seeds: clustering runs tried for free bones (see :func:`warpskin.ssdr.decompose`).
        mesh: prim path(s) of the meshes to skin (a string or a sequence of them);
            default: every animated mesh of a USD stage, decomposed together.
        layer: write OUT as a small layer over IN (IN sublayered by a relative
            path) instead of the whole asset; USD input only.
        rest_frame: frame (0-based) used as the rest pose.
        fps: frame rate of a mesh sequence.
        device: ``"cpu"`` or ``"cuda:N"``.
        skeleton_from: a UsdSkel RIG whose joints and motion are kept exactly; only
            the weights are solved (see :mod:`warpskin.rigs`).
        weights_from: a UsdSkel RIG whose skinned mesh (same vertices as the
            input) and weights are kept; the joints' motion is solved.
        add_bones: with ``skeleton_from``, this many free helper bones.
        lock_joints: with ``skeleton_from``, fnmatch patterns of the only joints kept
            fixed (the others are solved).
        correctives: R > 0 adds R corrective blend shapes after the fit (UsdSkel
            BlendShapes, see :func:`warpskin.ssdr.correctives.fit_correctives`).
        scaled_bones: free bones that also scale along their own axes (SkelAnimation
            ``scales``, see :mod:`warpskin.ssdr.bonemodels`).
        affine_bones: refused (UsdSkel joints hold translate/rotate/scale only); the
            Python API fits them.
        rigid_skeletons: bind each rigidly moving mesh of a production stage to its own
            one-joint Skeleton under its parent prim (its motion left in the transforms
            above), not to a joint of the shared skeleton: the layout Blender's USD importer
            plays right (docs/production_blender.md); one input only.
        keep_rest: free bones keep the input's rest points exactly (default: they are
            fitted too, see :func:`warpskin.ssdr.decompose`'s ``fit_rest``).
    """

    input: str | tuple[str, ...]
    output: str
    report: str | None = None
    bones: int | None = None
    skeleton: bool = False
    fixed_lengths: bool = False
    max_influences: int = 4
    iterations: int | None = None
    tolerance: float | None = None
    seed: int = 0
    init_seeds: int = 1
    mesh: str | tuple[str, ...] | None = None
    rest_frame: int | None = None
    fps: float = 24.0
    device: str = "cpu"
    skeleton_from: str | None = None
    weights_from: str | None = None
    add_bones: int = 0
    lock_joints: tuple[str, ...] = ()
    layer: bool = False
    correctives: int = 0
    scaled_bones: bool = False
    affine_bones: bool = False
    rigid_skeletons: bool = False
    keep_rest: bool = False

    def resolved(self) -> "DecomposeJob":
        """The job with the defaults that depend on other options filled in (free
        bones: 100 rounds at most, tolerance 1e-2; a skeleton: 40 and 1e-3; a given
        rig: 30 and 1e-3; 20 bones without a skeleton or rig), checked."""
        from .ssdr.stopping import ROUND_CAP, TOLERANCE  # the library's own defaults, one place (no Warp)

        given = self.skeleton_from or self.weights_from
        free = not (self.skeleton or given)
        rounds = ROUND_CAP if free else 40 if self.skeleton else 30
        job = replace(
            self,
            iterations=self.iterations if self.iterations is not None else rounds,
            tolerance=self.tolerance if self.tolerance is not None else (TOLERANCE if free else 1e-3),
            bones=self.bones if self.bones is not None or self.skeleton or given else 20,
            lock_joints=tuple(self.lock_joints or ()),
            mesh=_mesh_option(self.mesh),
        )
        _check_rig_options(job)
        if job.bones is not None:  # with a skeleton, None: chosen from the mesh once it is loaded
            _at_least("bones", job.bones, 1)
        _at_least("max_influences", job.max_influences, 1)
        _at_least("iterations", job.iterations, 1)
        if job.fixed_lengths and not job.skeleton:
            raise InputError("`fixed_lengths` needs `skeleton`: free bones have no joints to hold")
        if not job.tolerance >= 0.0:  # NaN fails too
            raise InputError(f"`tolerance` must be 0 or more, got {job.tolerance}")
        _check_beyond_options(job)
        if job.rigid_skeletons and len(job.inputs()) > 1:
            raise InputError("`rigid_skeletons` cannot be used with several takes: the rigid meshes' parents would "
                             "keep the first take's motion")  # fmt: skip
        if not 0.0 < job.fps < math.inf:
            raise InputError(f"`fps` must be a positive number, got {job.fps}")
        if job.layer and not all(_is_usd(s) for s in job.inputs()):
            raise InputError("`layer` needs a USD stage as input (a layer over a mesh sequence cannot be made)",
                             job.input)  # fmt: skip
        return job

    def inputs(self) -> tuple[str, ...]:
        """The input files, one per take."""
        return (self.input,) if isinstance(self.input, (str, Path)) else tuple(self.input)

    def solver_options(self) -> dict:
        """The options that decide the result (what a batch fingerprint records)."""
        skip = {"input", "output", "report", "device", "layer", "rigid_skeletons"}
        options = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in skip}
        # The rig options (and init_seeds) only when used: fingerprints of jobs without them stay as they were.
        for name, unset in (("skeleton_from", None), ("weights_from", None), ("add_bones", 0), ("lock_joints", ()),
                            ("correctives", 0), ("scaled_bones", False), ("affine_bones", False), ("init_seeds", 1),
                            ("keep_rest", False)):
            if options[name] == unset:
                del options[name]
        return options


@dataclass(frozen=True)
class ReduceJob:
    """What :func:`reduce_file` does (``warpskin reduce``): IN, a UsdSkel-skinned
    asset, to OUT with at most ``max_influences`` weights per vertex."""

    input: str
    output: str
    max_influences: int
    report: str | None = None
    mesh: str | None = None
    device: str = "cpu"


@dataclass(frozen=True)
class CompressJob:
    """What :func:`compress_file` does (``warpskin compress``): IN, a UsdSkel-skinned
    asset, to two-layer skinning with ``virtual_bones`` virtual bones (see
    :func:`warpskin.compress` for the options)."""

    input: str
    output: str
    virtual_bones: int
    report: str | None = None
    mesh: str | None = None
    dictionary_influences: int | None = None
    iterations: int = 100
    tolerance: float = 1e-5
    metric: str = "deformation"
    extrapolate: bool = True
    seed: int = 0
    device: str = "cpu"


def decompose_file(
    job: DecomposeJob, *, callback: ProgressCallback | None = None, exclusive: bool = True, quiet: bool = True
) -> Report:
    """Load ``job.input``, decompose it, write ``job.output`` (and ``job.report``).

    Args:
        job: the options (defaults filled in by :meth:`DecomposeJob.resolved`).
        callback: ``callback(iteration, e_rms)`` after every round (a progress bar).
        exclusive: the process runs nothing else meanwhile, so fd 2 may be
            silenced and the address space capped while loading (both are
            process-wide); ``False`` in a worker that runs several jobs at once.
        quiet: silence native libraries' own messages while loading.

    Returns:
        The report, ``input``/``output`` set, ``seconds`` of the whole job.

    Raises:
        WarpskinError: bad options, paths or input; a failure during the run.
    """
    start = time.perf_counter()
    job = job.resolved()
    sources = job.inputs()
    out, report_path = _check_outputs(sources, job.output, job.report)
    rig = job.skeleton_from or job.weights_from
    if rig:
        from .io.atomic import check_output_path

        check_output_path(job.output, inputs=(*sources, rig))  # OUT may not overwrite the RIG either

    load = partial(_load, job, sources, out, exclusive=exclusive, quiet=quiet)
    with _Files(load, partial(_write, out=out, job=job), sources, exclusive=exclusive and not rig) as files:
        report = _decompose(job, sources, out, files, callback=callback, exclusive=exclusive)
    return _finish(report, sources if len(sources) > 1 else sources[0], out, report_path, start)


#: Inputs up to this size on disk go through a helper process (their animation crosses a
#: pipe, and the helper keeps its copy for the write); above it the start-up is a small
#: part of the job anyway.
HELPER_MAX_BYTES = 128 << 20


def _helper_pays(sources) -> bool:
    try:
        files = [Path(str(s)) for s in sources]
        return all(f.is_file() for f in files) and sum(f.stat().st_size for f in files) <= HELPER_MAX_BYTES
    except OSError:
        return False  # the loader names what is wrong with the path


class _Files:
    """A job's loading and writing: in a helper process (:mod:`warpskin.helper`, forked here
    where one can be and pays: the helper imports OpenUSD and loads while this process imports
    and starts Warp), else in this process. ``load()`` returns the input, ``write(result)``
    writes OUT. A context: an error in the block stops the helper, and its partial outputs
    go with it."""

    def __init__(self, load: Callable, write: Callable, sources, *, exclusive: bool = True):
        self._load, self._write = load, write
        pays = exclusive and _helper_pays(sources) and helper_process.wanted()
        self.helper = helper_process.start(_file_work, load, write) if pays else None
        self._data = None

    def __enter__(self) -> "_Files":
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if self.helper is not None:
            self.helper.close(abort=kind is not None)

    def loaded(self):
        """The input, loaded here or received from the helper."""
        self._data = self._load() if self.helper is None else self.helper.receive()
        return self._data

    def write(self, result) -> None:
        """Write OUT from ``result`` (a Decomposition), here or in the helper."""
        if self.helper is None:
            self._write(result)
            return
        # The helper holds the animation already: the result goes without it where it is the same.
        same = result.animation is _animation_of(self._data)
        self.helper.send((replace(result, animation=None) if same else result, same))
        self.helper.receive()


def _file_work(channel, load: Callable, write: Callable) -> None:
    """The helper process's part of a job (see :class:`_Files`): load and send the input,
    then write the result it gets back."""
    data = load()
    channel.send(("ok", data))
    # The writers' OpenUSD modules (UsdUtils, UsdShade: ~35 ms on the 2-core VM) load now, while
    # the job starts Warp and solves, rather than after the solve, the command's last serial step.
    from .io import usd_production  # noqa: F401

    result, same = channel.receive()
    write(replace(result, animation=_animation_of(data)) if same else result)
    channel.send(("ok", None))


def _animation_of(data):
    # An input is an animation (decompose) or a skinned asset holding one (reduce, compress).
    return getattr(data, "animation", data)


def _decompose(job: DecomposeJob, sources, out: Path, files: "_Files", *, callback, exclusive: bool) -> Report:
    """:func:`decompose_file` from the checked job on: start Warp, take the animation from
    ``files`` (loaded here or by the helper), solve, write through ``files``."""
    from .device import context_beside, init_warp
    from .ssdr.solver import solve_modules

    device = init_warp(job.device)
    # Before the address-space cap of the load: a CUDA context maps far more than it touches. On
    # CUDA the solve's modules load meanwhile too (every decompose runs the SSDR solver's): the
    # horse's first solve in the command 0.35 -> 0.30 s on the H100 (benchmarks/command_time.py).
    # Not where other jobs of this process may be launching kernels (Warp's module loads are not
    # made to race), nor on the CPU, where loading them is Python work like the imports beside
    # it: the solver loads them there, and the horse's command took as long either way.
    influences = min(job.max_influences, job.bones or job.max_influences)
    beside = exclusive and device.is_cuda
    with context_beside(device, modules=(lambda: solve_modules(influences, device)) if beside else None):
        from .problem import check_problem

        if files.helper is not None:
            anim = files.loaded()  # from the helper, which has been loading meanwhile
        elif all(_is_usd(s) for s in sources):
            from .io import usd_read  # noqa: F401  (OpenUSD's libraries load beside the context)
    if files.helper is None:
        anim = files.loaded()  # after the context: the load's address-space cap spares it
    options = dict(max_influences=job.max_influences, iterations=job.iterations, tolerance=job.tolerance,
                   device=job.device, seed=job.seed, callback=callback)  # fmt: skip
    if job.skeleton_from or job.weights_from:
        from .rigs import decompose_with_rig

        return decompose_with_rig(job, anim, out, callback=callback)
    if job.skeleton:
        from .skeleton import default_start_bones, extract_skeleton

        bones = job.bones if job.bones is not None else default_start_bones(anim.vertex_count)
        check_problem(anim, bones, job.max_influences)
        result = extract_skeleton(anim, bones, fixed_lengths=job.fixed_lengths, **options)
    else:
        from .ssdr import decompose

        check_problem(anim, job.bones, job.max_influences)
        if job.scaled_bones:
            options["bone_model"] = "scaled"
        result = decompose(anim, job.bones, init_seeds=job.init_seeds, fit_rest=not job.keep_rest, **options)
    if job.correctives:
        from .ssdr.correctives import fit_correctives

        result = fit_correctives(result, job.correctives, device=job.device)
    if anim.parts:  # the solvers' reports measure the skinning; world space may differ
        result = replace(result, report=_world_report(result, device, measured=True))
    files.write(_with_bounds(result, device))
    report = result.report
    if anim.clips:
        report = replace(report, clips=[clip.name for clip in anim.clips])
    return report


def _load(job: DecomposeJob, sources, out: Path, *, exclusive: bool, quiet: bool):
    """The job's animation: its takes loaded (USD stages with their layout) and joined."""
    from .animation import join_clips
    from .io import load_animation
    from .resources import address_space_limit

    # USD stages keep their layout (takes, corrective shapes and given rigs too).
    production = all(_is_usd(s) for s in sources)
    if job.layer:
        from .io.usd_production import relative_source_path

        relative_source_path(sources[0], out)  # no relative path: an error before any work
    # Capped: a damaged file that claims huge arrays fails with an error instead
    # of meeting the OOM killer.
    cap = address_space_limit() if exclusive else contextlib.nullcontext()
    with silenced_stderr(exclusive and quiet), cap:
        if production:
            takes = [load_animation(s, mesh=job.mesh, rest_frame=job.rest_frame, fps=job.fps, scene=True)
                     for s in sources]  # fmt: skip
            if len({_layout(t) for t in takes}) > 1:
                if job.layer:
                    raise InputError("`layer`: the takes hold their meshes at different prim paths; a layer "
                                     "over the first one cannot carry the others", str(sources[1]))  # fmt: skip
                production = False  # takes of one character from different assets: a plain rig, as before
            else:
                anim = takes[0] if len(takes) == 1 else join_clips(takes, [clip_name(s) for s in sources])
        if not production:
            mesh = job.mesh[0] if job.mesh and len(job.mesh) == 1 else job.mesh
            takes = [load_animation(s, mesh=mesh, rest_frame=job.rest_frame, fps=job.fps) for s in sources]
            anim = takes[0] if len(takes) == 1 else join_clips(takes, [clip_name(s) for s in sources])
    if job.layer and not anim.parts:
        raise InputError(f"`layer`: the mesh {anim.mesh_path} has no parent prim to become the SkelRoot", str(sources[0]))
    return anim


def _write(result, out: Path, job: DecomposeJob) -> None:
    """OUT from the result: the input's layout kept (a production stage), or a plain rig."""
    if result.animation.parts:
        from .io.usd_production import write_production

        write_production(result, out, layer=job.layer, rigid_skeletons=job.rigid_skeletons)
    else:
        from .io import write_usd

        write_usd(result, out)


def clip_name(source: str) -> str:
    """A take's name: its file's stem (a folder's name for a mesh sequence)."""
    path = Path(str(source).rstrip("/\\") or source)
    return path.name if path.is_dir() else path.stem


def reduce_file(job: ReduceJob, *, quiet: bool = True) -> Report:
    """Load the skinned asset ``job.input``, reduce its weights, write ``job.output``.

    Returns:
        The :class:`~warpskin.report.ReductionReport`, files and seconds set.
    """
    start = time.perf_counter()
    _at_least("max_influences", job.max_influences, 1)
    out, report_path = _check_outputs(job.input, job.output, job.report)
    with _Files(partial(_load_skinned, job.input, job.mesh, quiet), partial(_write_usd, out=out), [job.input]) as files:
        from .compression import reduce_weights
        from .device import init_warp
        from .model import Decomposition
        from .problem import check_rig

        init_warp(job.device)
        rig = files.loaded()
        check_rig(rig.skinning, job.input)
        skinning, report = reduce_weights(rig.skinning, job.max_influences, device=job.device)
        result = Decomposition(rig.animation, skinning, rig.skeleton, report)
        files.write(_with_bounds(result, job.device))
    return _finish(result.report, job.input, out, report_path, start)


def _world_report(result, device, measured: bool = False):
    """:func:`~warpskin.metrics.world_report`, its world-space pass (where it needs one) in Warp on
    the job's device rather than in numpy a frame at a time."""
    from .metrics import world_pass_needed

    if not world_pass_needed(result, measured):
        return world_report(result, measured)
    from .kernels.playback import world_errors_of

    return world_report(result, measured, errors=world_errors_of(result, device))


def _with_bounds(result, device):
    """The result with its frames' skinned bounds (the SkelRoot's extent), from a Warp pass on the
    job's device: in numpy the writer took 38 ms for the horse's rig and 5.3 s for a 100k-vertex,
    300-frame one, the pass 9 ms and 0.6 s on 2 cores (benchmarks/results/cpu_oneoffs_s27/bounds_ab.py).
    Not for a production stage: its writer authors no such extent."""
    if result.animation.parts:
        return result
    from .kernels.playback import frame_bounds

    s = result.skinning
    return replace(result, bounds=frame_bounds(s.rest, s.indices, s.weights, s.transforms, device=device))


def _load_skinned(path, mesh, quiet: bool):
    from .io import load_skinned

    with silenced_stderr(quiet):
        return load_skinned(path, mesh=mesh)


def _write_usd(result, out: Path) -> None:
    from .io import write_usd

    write_usd(result, out)


def _write_two_layer(result, out: Path) -> None:
    from .io import write_two_layer

    write_two_layer(result, out)


def compress_file(job: CompressJob, *, callback: ProgressCallback | None = None, quiet: bool = True) -> Report:
    """Load the skinned asset ``job.input``, compress it to two layers, write ``job.output``.

    Returns:
        The :class:`~warpskin.report.TwoLayerReport`, files and seconds set.
    """
    start = time.perf_counter()
    _at_least("virtual_bones", job.virtual_bones, 2)
    if job.dictionary_influences is not None:
        _at_least("dictionary_influences", job.dictionary_influences, 1)
    _at_least("iterations", job.iterations, 1)
    if not job.tolerance >= 0.0:
        raise InputError(f"`tolerance` must be 0 or more, got {job.tolerance}")
    out, report_path = _check_outputs(job.input, job.output, job.report)
    with _Files(partial(_load_skinned, job.input, job.mesh, quiet), partial(_write_two_layer, out=out),
                [job.input]) as files:  # fmt: skip
        from .compression import check_compress, compress
        from .device import init_warp
        from .model import Decomposition

        init_warp(job.device)
        rig = files.loaded()
        check_compress(rig.skinning, job.virtual_bones, job.dictionary_influences, job.input)
        anim = rig.animation
        two_layer, report = compress(
            rig.skinning, job.virtual_bones, faces=(anim.face_counts, anim.face_indices), iterations=job.iterations,
            tolerance=job.tolerance, device=job.device, seed=job.seed, metric=job.metric,
            dictionary_influences=job.dictionary_influences, extrapolate=job.extrapolate, callback=callback,
        )  # fmt: skip
        result = Decomposition(anim, two_layer.skinning(), rig.skeleton, report, two_layer=two_layer)
        files.write(_with_bounds(result, job.device))
    return _finish(result.report, job.input, out, report_path, start)


def write_json(data: dict, path: str | Path) -> None:
    """Write ``data`` as indented JSON, atomically."""
    from .io.atomic import atomic_output

    with atomic_output(path) as tmp:
        Path(tmp).write_text(json.dumps(data, indent=2) + "\n")


def _check_rig_options(job: DecomposeJob) -> None:
    """The RIG options' combinations (``decompose --skeleton-from`` / ``--weights-from``)."""
    if job.skeleton_from and job.weights_from:
        raise InputError("`skeleton_from` and `weights_from` cannot be used together")
    given = "skeleton_from" if job.skeleton_from else "weights_from" if job.weights_from else None
    if given and job.skeleton:
        raise InputError(f"`skeleton` cannot be used with `{given}` (the rig gives the joints)")
    if given and job.bones is not None:
        raise InputError(f"`bones` cannot be used with `{given}` (the rig gives the joints; helpers: `add_bones`)")
    if job.add_bones < 0:
        raise InputError(f"`add_bones` must be 0 or more, got {job.add_bones}")
    if (job.add_bones or job.lock_joints) and not job.skeleton_from:
        raise InputError(f"`{'add_bones' if job.add_bones else 'lock_joints'}` needs `skeleton_from`")
    for path in (job.skeleton_from, job.weights_from):
        if path and not Path(path).is_file():
            raise InputError(f"`{given}` is not a file", path)


def _layout(anim) -> tuple:
    """What a production output keeps of a take: its SkelRoot prim and its meshes' paths."""
    return anim.space_path, tuple(p.path for p in anim.parts), tuple(p.path for p in anim.rigid_parts)


def _is_usd(path: str) -> bool:
    from .io.load import USD_EXTENSIONS

    return Path(str(path)).suffix.lower() in USD_EXTENSIONS and not Path(str(path)).is_dir()


def _mesh_option(mesh) -> tuple[str, ...] | None:
    """``mesh`` as a tuple of prim paths (a string is one path), or ``None``."""
    if mesh is None:
        return None
    paths = (mesh,) if isinstance(mesh, str) else tuple(str(m) for m in mesh)
    return paths or None


def _check_beyond_options(job: DecomposeJob) -> None:
    """``--correctives``, ``--scaled-bones``, ``--affine-bones``: what they combine with."""
    if job.affine_bones:
        raise InputError(
            "`affine_bones` cannot be written to USD: UsdSkel joints hold translate, rotate and per-axis scale "
            "only (use `scaled_bones`, or fit affine bones with the Python API: "
            "warpskin.decompose(anim, bones, bone_model='affine'))"
        )
    if job.correctives < 0:
        raise InputError(f"`correctives` must be 0 or more, got {job.correctives}")
    given = "skeleton_from" if job.skeleton_from else "weights_from" if job.weights_from else None
    if job.correctives and given:
        raise InputError(f"`correctives` cannot be used with `{given}` yet")
    if job.scaled_bones and (job.skeleton or given):
        raise InputError(f"`scaled_bones` cannot be used with `{'skeleton' if job.skeleton else given}`: "
                         "only free bones scale")  # fmt: skip


def _at_least(name: str, value: int, least: int) -> None:
    if value < least:
        raise InputError(f"`{name}` must be at least {least}, got {value}")


def _check_outputs(source, output: str, report: str | None) -> tuple[Path, Path | None]:
    """Refuse bad OUT / report paths before any work (neither may be an input)."""
    from .io.atomic import check_output_path

    sources = (source,) if isinstance(source, (str, Path)) else tuple(source)
    out = check_output_path(output, inputs=sources)
    report_path = None
    if report:
        report_path = check_output_path(report, inputs=(*sources, output), extensions=(".json",))
    return out, report_path


def _finish(report: Report, source, out: Path, report_path: Path | None, start: float) -> Report:
    """The solver's report with the files and the job's seconds; written when asked."""
    source = str(source) if isinstance(source, (str, Path)) else [str(s) for s in source]
    report = replace(report, input=source, output=str(out), solve_seconds=report.seconds,
                     seconds=time.perf_counter() - start)  # fmt: skip
    if report_path is not None:
        write_json(report.to_dict(), report_path)
    return report
