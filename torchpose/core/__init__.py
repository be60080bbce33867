"""The core: what every stage shares and nothing in it depends on a stage.

- :mod:`torchpose.core.types`: the frozen tensor dataclasses (:class:`Rects`, :class:`Candidates`, :class:`Pose`,
  :class:`Track`) with their documented shapes;
- :mod:`torchpose.core.body`: the 10 parts, their sizes, hinges and the thesis's two trees; the joints of the
  puppet's sticks;
- :mod:`torchpose.core.config`: the structured configs, the one place each default lives;
- :mod:`torchpose.core.errors`: the errors a user can act on (one line, an exit status).
"""
