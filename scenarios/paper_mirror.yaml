# The paper's mirror trial: a 3 mm mirror square to the robot, sprayed from r = 100 mm, scanned at 50 mm/s.
name: paper_mirror
description: the paper's set-up on the 3 mm mirror (section IV), azimuth 0
plate:
  material: mirror
  azimuth_deg: 0.0
room:
  temperature_c: 23.0
  humidity_pct: 50.0
spray:
  distance_mm: 100.0
scan:
  speed_mm_s: 50.0
  t_completion_s: 6.0
