# The New Dimensions in Testimony camera array (seed 5.2.1): 50 Panasonic X900MK 60 fps
# progressive camcorders, each 4 m from the subject, spread over 180 degrees of azimuth
# around the subject's front (+Z front, Y up), 1920x1080 in portrait orientation
# (width 1080, height 1920). Cameras stand at chest height, level, and aim at the upper
# body (0.3 m below the head); the vertical field of view frames about 1.2 m.
name: ndt-50
description: 50 portrait 1080x1920 60 fps camcorders 4 m away over 180 degrees (seed 5.2.1)
seed_section: "5.2.1"
width: 1080
height: 1920
focal_px: 6400.0
fps: 60.0
exposure_ms: 16.667
mono: false
distance: 4.0
target: [0.0, -0.3, 0.0]
rings:
  - elevation_deg: -4.3
    azimuth_range_deg: [-90.0, 90.0]
    count: 50
