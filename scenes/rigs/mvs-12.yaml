# The chapter 3 capture rig (seed 3.6): 12 Ximea monochrome 2048x2048 machine-vision
# cameras, shutter synchronised with the LEDs at 72 Hz, 2 ms exposure. The seed gives no
# positions; here two rings of 6 look at the head (the origin) from 1.2 m, spread over
# the front hemisphere (+Z is the subject's front). An 18 degree field of view
# (about a 35 mm lens on an 11 mm sensor) frames a 0.38 m square at the head.
name: mvs-12
description: 12 monochrome 2048x2048 cameras, 72 Hz, 2 ms, 1.2 m from the head (seed 3.6)
seed_section: "3.6"
width: 2048
height: 2048
fov_deg: 18.0
fps: 72.0
exposure_ms: 2.0
mono: true
distance: 1.2
target: [0.0, 0.0, 0.0]
rings:
  - elevation_deg: -5.0
    azimuth_deg: [-75.0, -45.0, -15.0, 15.0, 45.0, 75.0]
  - elevation_deg: 25.0
    azimuth_deg: [-60.0, -30.0, -10.0, 10.0, 30.0, 60.0]
