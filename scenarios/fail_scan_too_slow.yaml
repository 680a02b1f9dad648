# Failure case: a 10 mm/s scan cannot finish before the mist dries; the trial refuses it up front with the numbers.
name: fail_scan_too_slow
description: arc scan at 10 mm/s, below the paper's minimum (~17 mm/s for r = 100 mm, T_completion = 6 s)
extends: paper_mirror.yaml
scan:
  speed_mm_s: 10.0
