# @package _global_
# preset=hand_set: the hand-set values of the group files (conf/build/default.yaml, conf/detect/default.yaml,
# motion=none, variant=single_frame), nothing overridden: the project's defaults before experiments/tune.py
# chose preset=default by leave-one-clip-out cross-validation.
