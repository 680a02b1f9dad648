# The paper's protocol: mirror and transparent glass at azimuth -20, 0, +20 deg, three trials (seeds 0, 1, 2) each.
name: paper_protocol
description: the paper's azimuth-accuracy protocol (section IV), 2 materials x 3 azimuths x 3 seeds, r = 100 mm, 50 mm/s
extends: paper_mirror.yaml
background: none
spray:
  distance_mm: 100.0
scan:
  speed_mm_s: 50.0
  t_completion_s: 6.0
sweep:
  grid:
    plate.material: [mirror, glass]
    plate.azimuth_deg: [-20.0, 0.0, 20.0]
    seed: [0, 1, 2]
