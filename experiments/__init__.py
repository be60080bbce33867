"""The measurements behind docs/results: a small library (:mod:`experiments.common`) and one script per study,
each run from the repository root as ``python -m experiments.<script> [args]`` (``--help`` lists its options).

Scripts and what each measures:

- :mod:`~experiments.detection`: the full tracker on every clip, per preset (default, hand_set, thesis):
  side-agnostic strict PCP per part type (tables ``detection`` and ``accuracy``; overlay stills).
- :mod:`~experiments.temporal`: single_frame against the temporal variants (mode_parent, sample_marginal) with
  every motion model: PCP and jitter per clip, and a summary per group of clips.
- :mod:`~experiments.tune`: a random search of the detection thresholds and the motion model, checked
  leave-one-clip-out (the defaults of ``preset=default`` come from it).
- :mod:`~experiments.learn`: kinematic and motion potentials fitted to the reference poses, checked
  leave-one-clip-out.
- :mod:`~experiments.model_building`: stage 1 alone: the chosen frame, its pose's PCP, the appearance model's
  pixel classification (and, with ``--figures``, :mod:`~experiments.figures_model_building`'s panel).
- :mod:`~experiments.figures_model_building`: stage 1's pictures for one clip (edges, chamfer cost,
  candidates, the chosen pose).
- :mod:`~experiments.frame_choice`: the (frame, person height) each ``build.scale_by`` rule keeps, against the
  best found pose.
- :mod:`~experiments.oracle_build`: the tracker with stage 1's pose replaced by the reference's: how much of
  detection's error is model building's.
- :mod:`~experiments.study`: the thesis's Tables 6.1 and 6.2 (candidate search precision of stage 2 and of
  stage 1) as Hydra sweeps (experiments/conf/).
- :mod:`~experiments.benchmark`: ``torchpose bench`` (speed against an OpenCV/numpy baseline) as a table.

Every script publishes through :func:`experiments.common.publish`: docs/results/<name>.csv and .md (with the
command, commit and date they came from), figures in docs/figures/, and the same table between the
``<!-- begin: <name> -->`` / ``<!-- end: <name> -->`` markers of docs/results.md, README.md and the other docs
that hold them. ``TORCHPOSE_DOCS=DIR`` publishes into DIR instead; ``TORCHPOSE_CACHE=DIR`` moves the
model-building cache (experiments/cache/).
"""
