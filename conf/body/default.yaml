# Body model: 10 rectangular parts whose sizes follow from one person height (pixels, at the processing
# scale) through the proportions below, the hinge points where children attach, and the two trees of the
# thesis. Every size can be overridden in pixels, e.g. `body.sizes.torso.length=40`.
person_height: 120.0
# Fraction of person_height of each part type's long axis, and its width as a fraction of that length.
# Lengths follow the stick convention of ../shared/data/README.md (neck->pelvis, shoulder->elbow, ...),
# so that a puppet drawn at these sizes matches the reference sticks: the lengths are the median 2-D stick
# lengths of the MediaPipe references of ../shared/data relative to the torso (8 clips); widths follow the
# appearance study (../shared/notes/appearance-upper-bound.md).
proportions:
  torso:     {length: 0.30,  width: 0.50}
  head:      {length: 0.18,  width: 0.65}
  upper_arm: {length: 0.165, width: 0.32}
  lower_arm: {length: 0.145, width: 0.30}
  upper_leg: {length: 0.22,  width: 0.38}
  lower_leg: {length: 0.22,  width: 0.32}
# Explicit sizes in pixels (at the processing scale) override the proportions: {part_type: {length, width}}.
sizes: {}
# Where a child's proximal end attaches to its parent: a fraction along the parent's long axis,
# 0 = the parent's proximal end, 1 = its distal end (torso: 0 = neck, 1 = pelvis).
hinges:
  head: 0.0
  upper_arm: 0.05
  lower_arm: 1.0
  upper_leg: 1.0
  lower_leg: 1.0
# The two trees: (child, parent) edges, root first. stylised = the lateral walking pose of thesis 4.2
# (one arm, both legs, head); single = the single-arm single-leg structure of thesis 5.2.
trees:
  stylised:
    - [head, torso]
    - [upper_arm_1, torso]
    - [lower_arm_1, upper_arm_1]
    - [upper_leg_1, torso]
    - [lower_leg_1, upper_leg_1]
    - [upper_leg_2, torso]
    - [lower_leg_2, upper_leg_2]
  single:
    - [head, torso]
    - [upper_arm_1, torso]
    - [lower_arm_1, upper_arm_1]
    - [upper_leg_1, torso]
    - [lower_leg_1, upper_leg_1]
