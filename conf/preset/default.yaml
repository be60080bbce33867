# @package _global_
# The project's defaults (see conf/build/default.yaml and conf/detect/default.yaml): nothing overridden.
