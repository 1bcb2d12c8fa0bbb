# The 41 "evenly distributed" of the 146 conditions of ndt-146 (seed 5.3.4), chosen by
# Dome.even_subset (greedy farthest-point order starting from the top). The LEDs of
# the other 105 conditions stay off.
name: ndt-146-41
description: 41 evenly chosen of the 146 conditions of ndt-146 (seed 5.3.4)
seed_section: "5.3.4"
base: ndt-146
even_subset: 41
