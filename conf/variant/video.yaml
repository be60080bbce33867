# Video-level inference: the torso's best track over the whole clip (a chain in time with an absent state and
# entry / exit costs, exact), then each frame's limbs given the torso (Algorithm 1's prior for the limbs).
name: video
