"""The two-frame pictorial structures (thesis 5.2.2): stage 2 frame by frame, each frame's tree given the
previous frame's modes (Algorithm 1, ``variant=mode_parent``) or samples (Algorithm 2, ``sample_marginal``) as
a motion prior (:mod:`torchpose.temporal.priors`).

The potentials and candidates of a chunk stay batched (:meth:`torchpose.stage2.detect.Detector.begin`); only the
trees run frame by frame, in order, carrying a :class:`TemporalState` from one frame (and chunk) to the next.

References:
    D. Ramanan, D. A. Forsyth, A. Zisserman. Tracking People by Learning Their Appearance. PAMI 29(1), 2007.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from torchpose.core.body import PARTS, Body
from torchpose.core.config import DetectConfig, MotionConfig, VariantConfig, typed
from torchpose.model.appearance import AppearanceModel
from torchpose.model.motion import MotionParams, motion_params
from torchpose.stage2.detect import Detection, Detector, cat_detections, frame_generators, pick
from torchpose.temporal.priors import check_variant, mode_parent_prior, sample_marginal_prior
from torchpose.temporal.state import TemporalState, floored, predicted, state_of
from torchpose.temporal.video import VideoDetector

__all__ = ["TemporalState", "SequentialDetector", "make_detector", "floored", "predicted", "state_of"]

_TORSO = PARTS.index("torso")


class SequentialDetector:
    """A :class:`~torchpose.stage2.detect.Detector` run frame by frame with a motion prior.

    Args:
        detector: the single-frame detector (its pieces :meth:`~torchpose.stage2.detect.Detector.begin`,
            ``prepare`` and ``infer`` are used, so a subclass that changes them changes this too).
        motion: the ``motion`` config (:func:`torchpose.model.motion.motion_params`; ``None`` = no motion model).
        variant: ``mode_parent`` (Algorithm 1) or ``sample_marginal`` (Algorithm 2).
        motion_floor: the motion prior of every candidate is clamped at ``log(motion_floor)`` below the best
            one's (:func:`floored`); ``None`` = ``detect.motion_floor`` of the detector's config.
    """

    def __init__(
        self,
        detector: Detector,
        motion: MotionConfig | MotionParams | Any = None,
        variant: str = VariantConfig.name,
        motion_floor: float | None = None,
    ):
        if check_variant(str(variant)) in ("single_frame", "video"):
            raise ValueError(
                "SequentialDetector runs mode_parent or sample_marginal; single_frame is the Detector, video the "
                "VideoDetector"
            )
        self.detector = detector
        self.variant = str(variant)
        self.motion = motion_params(motion)
        self.motion_floor = float(detector.cfg.motion_floor if motion_floor is None else motion_floor)

    @property
    def cfg(self) -> DetectConfig:
        return self.detector.cfg

    def __call__(
        self,
        frames: Tensor,
        foreground: Tensor | None = None,
        generator: torch.Generator | None = None,
        keep_potentials: bool = False,
        state: TemporalState | None = None,
        exclude: Any = None,
    ) -> Detection:
        """Detect the person in ``frames`` ``(T, 3, H, W)`` in order. ``state``: the carry from the previous chunk
        (:attr:`Detection.state`); ``None`` starts a new sequence (its first frame is detected by the
        single-frame structure). The result's ``state`` is the carry into the next chunk. ``exclude``: the torsos
        other people hold in these frames (:class:`~torchpose.temporal.people.Exclusion`), penalised in the
        tree."""
        prob, preps, seed = self.detector.begin(frames, foreground, generator, keep_potentials)
        return self._sequential(preps, generator, state, seed, prob, exclude)

    def _sequential(
        self, preps: list, generator, state: TemporalState | None, seed: int | None, prob: Tensor, exclude=None
    ) -> Detection:
        """Frames in order, each frame's tree given the previous frame's modes (Algorithm 1) or samples
        (Algorithm 2) as a motion prior (``extra_unary``). A ``None`` entry of ``preps`` (gated scale search) is
        prepared from ``prob`` for a frame only when the base factor's evidence there is below
        ``detect.scale_search_below``."""
        d = self.detector
        tree = d.bodies[0].trees["single"]
        gated = d.search_below is not None
        order = [d.base] + [i for i in range(len(preps)) if i != d.base] if gated else range(len(preps))
        T = preps[d.base if gated else 0].unary[_TORSO].shape[0]
        dets = []
        for t in range(T):
            best = None
            for i in order:
                prep, r = preps[i], slice(t, t + 1)
                if prep is None:
                    if float(best.evidence[0]) >= d.search_below:
                        break  # the base factor is good enough here (base first in order)
                    prep, r = d.prepare(prob[t : t + 1], i, generator), slice(0, 1)
                extra = None
                if state is not None and self.motion.model != "none":
                    cand = {p: v[r] for p, v in prep.rects.items()}
                    prev = predicted(state) if self.motion.predict == "torso_velocity" else state
                    if self.variant == "mode_parent":
                        extra = mode_parent_prior(prev.modes, cand, self.motion, tree)
                    else:
                        extra = sample_marginal_prior(
                            prev.sample_rects, prev.sample_present, prev.sample_logw, cand, self.motion, tree
                        )
                    extra = {p: floored(v, self.motion_floor) for p, v in extra.items()}
                if exclude is not None:
                    pen = exclude.penalty(slice(t, t + 1), prep.rects[_TORSO][r])
                    extra = dict(extra or {})
                    extra[_TORSO] = pen if _TORSO not in extra else extra[_TORSO] + pen
                det = d.infer(prep, i, r, frame_generators(seed, i, [t], generator), extra, pool=False)
                best = det if best is None else pick(best, det, d.scale_prior)
            dets.append(best)
            new = state_of(best, tree) if bool(best.track.present[0, _TORSO]) else None
            if new is not None and state is not None:
                new.velocity = new.modes.rects.center[:, _TORSO] - state.modes.rects.center[:, _TORSO]
            state = new
        out = cat_detections(dets)
        out.state = state
        return out


def make_detector(
    body: Body,
    appearance: AppearanceModel,
    image_size: tuple[int, int],
    detect: Any = None,
    device: torch.device | str = "cpu",
    motion: Any = None,
    variant: str | VariantConfig = VariantConfig.name,
    detector_cls: type[Detector] = Detector,
    **kw: Any,
) -> Detector | SequentialDetector | VideoDetector:
    """Stage 2 as the config asks: the single-frame :class:`~torchpose.stage2.detect.Detector` for
    ``variant=single_frame``, a :class:`~torchpose.temporal.video.VideoDetector` around it for ``video``, else a
    :class:`SequentialDetector` around it (``motion``: the ``motion`` config; ``variant``: a name or the
    ``variant`` config). ``detector_cls``: a :class:`~torchpose.stage2.detect.Detector` subclass (e.g. with
    learned potentials), ``kw`` its extra arguments."""
    vcfg = variant if isinstance(variant, VariantConfig) else VariantConfig(check_variant(str(variant)))
    det = detector_cls(body, appearance, image_size, typed(detect, DetectConfig, "detect."), device, **kw)
    if vcfg.name == "single_frame":
        return det
    if vcfg.name == "video":
        return VideoDetector(det, motion, vcfg)
    return SequentialDetector(det, motion, vcfg.name)
