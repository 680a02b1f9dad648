# Failure case: sprayed from 120 mm, beyond the humidifier's ~100 mm reach, no mist forms and no normal is found.
name: fail_too_far
description: spray from 120 mm (paper - no mist forms beyond about 100 mm); the estimate must refuse, not guess
extends: paper_mirror.yaml
spray:
  distance_mm: 120.0
