"""What a run reports: typed figures, written as the CLI's ``--report`` JSON.

Every solver returns one of these dataclasses in ``Decomposition.report``;
:meth:`Report.to_dict` gives the JSON object (unset fields left out). The
E_RMS figures follow :mod:`warpskin.metrics`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(kw_only=True)
class Report:
    """Figures of one solve.

    Attributes:
        e_rms: E_RMS of the result (1000 x RMS vertex error / rest bounding-box diagonal).
        max_error: largest vertex error on the same scale.
        frame_e_rms: E_RMS of each frame, [frame_count].
        vertices, frames, bones, max_influences: the problem's size (bones and
            influences as the result really has them).
        iterations: solver rounds run.
        device: the Warp device that ran it.
        seconds: wall time of the solve (of the whole command once the file
            pipeline has set ``solve_seconds``).
        history, history_seconds: E_RMS after each round, and the seconds since
            the loop started at that point.
        tolerance, seed: the settings that decide where the solve stops and starts.
        stopped_by: why the rounds ended: ``"tolerance"`` (a round gained less than
            it), ``"cap"`` (``iterations`` ran out first) or ``"exact"`` (nothing left
            to fit); unset where a solver does not say.
        upload_seconds, init_seconds, iterate_seconds: the phases of a decomposition.
        input, output, solve_seconds: set by :mod:`warpskin.pipeline` (the files,
            and the solver's own seconds when ``seconds`` is the command's).
        clips: the takes' names, when several were fitted together.
        meshes, rigid_meshes: a production stage's meshes decomposed together,
            and those played rigidly by one joint each (set by the pipeline;
            the error figures are then measured in world space).
        bone_model: ``"scaled"`` or ``"affine"`` bones (unset: rigid), see
            :mod:`warpskin.ssdr.bonemodels`.
        correctives: R, the corrective blend shapes added (unset: none); ``e_rms``,
            ``max_error`` and ``frame_e_rms`` then include the correction and
            ``e_rms_lbs`` / ``max_error_lbs`` are the skinning's alone.
        corrective_floats: the shapes' stored floats (nonzero offsets x 3, plus
            one weight per shape and frame).
        rest_shift, rest_shift_max: mean and largest distance of the fitted rest
            points from the input's, on the E_RMS scale (unset: the input's kept).
    """

    e_rms: float
    max_error: float
    frame_e_rms: list[float]
    vertices: int
    frames: int
    bones: int
    max_influences: int
    iterations: int
    device: str
    seconds: float
    history: list[float] | None = None
    history_seconds: list[float] | None = None
    tolerance: float | None = None
    stopped_by: str | None = None
    seed: int | None = None
    upload_seconds: float | None = None
    init_seconds: float | None = None
    iterate_seconds: float | None = None
    input: str | list[str] | None = None
    output: str | None = None
    solve_seconds: float | None = None
    clips: list[str] | None = None
    meshes: list[str] | None = None
    rigid_meshes: list[str] | None = None
    bone_model: str | None = None
    correctives: int | None = None
    corrective_floats: int | None = None
    e_rms_lbs: float | None = None
    max_error_lbs: float | None = None
    rest_shift: float | None = None
    rest_shift_max: float | None = None

    def to_dict(self) -> dict:
        """The figures as a JSON-ready dict; fields that were not set are left out."""
        return {key: value for key, value in asdict(self).items() if value is not None}


@dataclass(kw_only=True)
class SkeletonReport(Report):
    """A skeleton extraction's figures (:func:`warpskin.extract_skeleton`).

    Attributes:
        joints: joints of the extracted hierarchy (``bones`` is the same count).
        start_bones: bones of the over-complete start.
        root: name of the root joint.
        bone_length_change: largest change of a parent-child joint distance over
            the animation, as a fraction of the rest bounding-box diagonal.
        smoothness, joint_weight: the weights of the smoothness and joint terms.
        fixed_lengths: whether the bones kept their lengths (joints held exactly).
    """

    joints: int
    start_bones: int
    root: str
    bone_length_change: float
    smoothness: float
    joint_weight: float
    fixed_lengths: bool = False


@dataclass(kw_only=True)
class ReductionReport(Report):
    """A weight reduction's figures (:func:`warpskin.reduce_weights`); E_RMS is
    against the input rig's own deformation.

    Attributes:
        truncation_e_rms, truncation_max_error: the baseline (K largest weights, renormalised).
        input_max_influences: the most influences a vertex had in the input.
        reference: what the errors are measured against.
    """

    truncation_e_rms: float
    truncation_max_error: float
    input_max_influences: int
    reference: str = "the input rig's own deformation"


@dataclass(kw_only=True)
class TwoLayerReport(Report):
    """The two-layer model's figures (:func:`warpskin.compress`); E_RMS is
    against the input rig's own deformation.

    Attributes:
        metric: ``"deformation"`` or ``"weights"``.
        virtual_bones: V, the dictionary size.
        dictionary_influences: the most master bones a virtual bone uses.
        card_dictionary, card_two_layer, card_weights: stored weights: card(D),
            card(D) + card(A), and card(W) of the input rig.
        input_max_influences: the most influences a vertex had in the input.
        reference: what the errors are measured against.
    """

    metric: str
    virtual_bones: int
    dictionary_influences: int
    card_dictionary: int
    card_two_layer: int
    card_weights: int
    input_max_influences: int
    reference: str = "the input rig's own deformation"


@dataclass(kw_only=True)
class RigReport(Report):
    """Figures of a solve on a given rig (:mod:`warpskin.ssdr.given`, ``decompose
    --skeleton-from`` / ``--weights-from``).

    Attributes:
        mode: ``"weights"`` (weights for given transforms), ``"transforms"``
            (motion for given weights) or ``"rig"`` (some bones free or helpers added).
        locked_bones: bones whose transforms were kept exactly.
        helper_bones: free helper bones added to the given ones.
        smoothness: omega of the weight smoothing (0 when the weights were given).
        rig: the rig file the bones came from (set by :mod:`warpskin.rigs`).
        joints_unchanged: the given joints' animation was copied, not re-solved.
    """

    mode: str
    locked_bones: int
    helper_bones: int
    smoothness: float
    rig: str | None = None
    joints_unchanged: bool | None = None
