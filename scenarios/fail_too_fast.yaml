# Failure case: a one-way spray pass of 1.5 s leaves almost no mist (paper - a one-way spray under 2 s fails).
name: fail_too_fast
description: one-way spray passes of 1.5 s (paper - under 2 s the misted area is nearly zero)
extends: paper_mirror.yaml
spray:
  one_way_time_s: 1.5
