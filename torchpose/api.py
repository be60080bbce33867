"""The public Python API: the batched pieces of the tracker, for models of one's own.

Every name here is stable: it keeps its signature and meaning within a major version (see docs/changelog.md).
Each takes tensors on any device and of any float dtype (float32 for speed, float64 for gradient checks) and
gives results on the same device; the ones marked *differentiable* pass gradients to their float inputs, and
the tests check them with ``torch.autograd.gradcheck`` in float64.

Shapes: ``T`` (or ``B``) frames, ``H x W`` pixels at the processing scale, 6 part types (:data:`PART_TYPES`), 10
parts (:data:`PARTS`), ``O`` orientations, ``K`` candidates of a tree node.

**Data** -- :class:`Body` (part sizes, hinges, trees), :class:`Rects` (centre ``(..., 2)``, angle, length, width),
:class:`Candidates` (``rects (T, K)``, ``logscore (T, K)``, ``valid (T, K)``), :class:`Track`.

**Part maps -> part potentials** (stage 2, thesis 5.1):

- :func:`part_probability_maps` ``(frames (T, 3, H, W), AppearanceModel) -> (T, 6, H, W)``: the colour models' maps.
- :class:`PartNet` ``(T, 3, H, W) -> logits (T, 6, H, W)``, *differentiable*; :func:`load_partnet`,
  :func:`save_partnet`, :func:`fuse_maps` (*differentiable*), :func:`part_targets` (rasterised reference parts),
  :func:`pixel_loss` (class-balanced cross-entropy, *differentiable*).
- :class:`PartFilters` ``(body, (H, W), stride=s)``, called on maps ``(T, 6, H, W)`` -> log-potentials
  ``(T, 6, O, ceil(H / s), ceil(W / s))``, all orientations at once, *differentiable* (:func:`part_potentials`).
- :func:`candidates_from_potentials` ``(T, 6, O, H', W') -> {type: Candidates (T, K)}`` (positions are picked,
  not differentiable; read scores back with :func:`potential_at`, *differentiable*).
- :func:`detect_unary` ``Candidates (T, K) -> (T, K)`` the tree's image likelihood, *differentiable*.

**Chamfer costs** (stage 1, thesis 4.1): :func:`oriented_edges` ``(T, 3, H, W) -> Edges`` and
:func:`chamfer_cost` ``(Edges, lengths (N,), widths (N,)) -> ChamferResult`` (``cost (T, N, H, W)``).

**The tree** (thesis 5.2): :func:`general_pairwise` / :func:`stylised_pairwise` (``{child: (T, K_c, K_p)}``
kinematic log-potentials, *differentiable* in the rectangles where smooth), :func:`upward_messages`,
:func:`root_log_posterior`, :func:`sample_tree`, :func:`sample_posterior` (messages, root posterior, samples),
:func:`log_partition` ``-> (T,)`` and :func:`tree_log_likelihood` / :func:`set_log_likelihood` (*differentiable*),
:func:`correct_candidates` (which candidates match a reference, by PCP), :func:`find_modes` /
:func:`modes_from_samples` (mean-shift modes of the samples).

**Motion** (thesis 5.2.2): :class:`MotionParams`, :func:`motion_params`, :func:`motion_log_potential`
``(prev (T, K_p), cur (T, K_c)) -> (T, K_p, K_c)``, *differentiable*.

**Training** -- :class:`TreeLoss` (``-log p(every part of a tree sample is correct)`` of part maps, through the
filters, candidates and tree above), :func:`train_partnet`, :class:`TrainConfig`, :func:`clip_examples`.

**The tracker** -- :class:`Tracker` (``Tracker(overrides=[...]).track("clip.mp4")``) and :func:`load` (the typed
config).
"""

from __future__ import annotations

from torchpose.core.body import PART_TYPES, PARTS, Body
from torchpose.core.config import load
from torchpose.core.types import Candidates, Rects, Track
from torchpose.model.appearance import AppearanceModel, part_probability_maps
from torchpose.model.inference import root_log_posterior, sample_posterior, sample_tree, upward_messages
from torchpose.model.learn import (
    correct_candidates,
    log_partition,
    potential_at,
    set_log_likelihood,
    tree_log_likelihood,
)
from torchpose.model.modes import find_modes, modes_from_samples
from torchpose.model.motion import MotionParams, motion_log_potential, motion_params
from torchpose.model.partnet import PartNet, fuse_maps, load_partnet, part_targets, pixel_loss, save_partnet
from torchpose.model.potentials import GeneralParams, StylisedParams, general_pairwise, stylised_pairwise
from torchpose.ops.chamfer import chamfer_cost
from torchpose.ops.edges import oriented_edges
from torchpose.stage2.detect import detect_unary
from torchpose.stage2.filters import PartFilters, candidates_from_potentials, part_potentials
from torchpose.tracker import Tracker
from torchpose.train.partmaps import TrainConfig, TreeLoss, clip_examples, train_partnet

__all__ = [
    "PARTS",
    "PART_TYPES",
    "AppearanceModel",
    "Body",
    "Candidates",
    "GeneralParams",
    "MotionParams",
    "PartFilters",
    "PartNet",
    "Rects",
    "StylisedParams",
    "Track",
    "Tracker",
    "TrainConfig",
    "TreeLoss",
    "candidates_from_potentials",
    "chamfer_cost",
    "clip_examples",
    "correct_candidates",
    "detect_unary",
    "find_modes",
    "fuse_maps",
    "general_pairwise",
    "load",
    "load_partnet",
    "log_partition",
    "modes_from_samples",
    "motion_log_potential",
    "motion_params",
    "oriented_edges",
    "part_potentials",
    "part_probability_maps",
    "part_targets",
    "pixel_loss",
    "potential_at",
    "root_log_posterior",
    "sample_posterior",
    "sample_tree",
    "save_partnet",
    "set_log_likelihood",
    "stylised_pairwise",
    "train_partnet",
    "tree_log_likelihood",
    "upward_messages",
]
