# Beyond the paper: azimuth -40..40 and elevation -20..20 with the elevation scan, on mirror and on glass over photos.
name: wide_sweep
description: azimuth -40..40 deg x elevation -20..20 deg (step 20 / 10) with scan.elevation, mirror and glass over 3 photos
extends: paper_mirror.yaml
scan:
  elevation: true
sweep:
  list:
    - {plate.material: mirror, background: none}
    - {plate.material: glass, background: coffee}
    - {plate.material: glass, background: rocket}
    - {plate.material: glass, background: chelsea}
  grid:
    plate.azimuth_deg: [-40.0, -20.0, 0.0, 20.0, 40.0]
    plate.elevation_deg: [-20.0, -10.0, 0.0, 10.0, 20.0]
