# Glass over real scenes: a plain wall, 3 indoor and 3 outdoor photos (as the paper's ETH3D test), azimuth -20, 0, +20.
name: backgrounds
description: glass in front of none / coffee, astronaut, camera (indoor) / rocket, chelsea, grass (outdoor) at 3 azimuths
extends: paper_glass.yaml
sweep:
  grid:
    background: [none, coffee, astronaut, camera, rocket, chelsea, grass]
    plate.azimuth_deg: [-20.0, 0.0, 20.0]
