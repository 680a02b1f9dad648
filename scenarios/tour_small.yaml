# A small, cheap sweep for the notebook tour: mirror and glass at azimuth 20, one seed, a smaller camera.
name: tour_small
description: two trials at reduced cost (640x360 camera, one round trip) for the tour notebook
extends: paper_mirror.yaml
plate:
  azimuth_deg: 20.0
camera:
  width: 640
  height: 360
wipe:
  round_trips: 1
sweep:
  grid:
    plate.material: [mirror, glass]
