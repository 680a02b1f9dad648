# The paper's transparent-glass trial: the same protocol on 3 mm glass in front of a plain wall.
name: paper_glass
description: the paper's set-up on 3 mm transparent glass with a textureless wall behind, azimuth 0
extends: paper_mirror.yaml
plate:
  material: glass
background: none
