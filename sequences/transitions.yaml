# The transition benchmark: every Table I transition of both modes, each from rest
# (docs/theory.md §11-12). A sequence has one mode, so this suite lists one file per mode;
# `icrsync compare sm nm to --sequence sequences/transitions.yaml` runs both.
name: transitions
sequences:
  - transitions_point_turn.yaml
  - transitions_ackermann.yaml
