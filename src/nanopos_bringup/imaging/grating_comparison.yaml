# The imaging experiment of issue 13: the same calibration grating scanned at 10 lines/s and at
# the thesis' 80 Hz line rate with open-loop linear feed-forward, hysteresis compensation, DI, MRC
# and DI + RC; one figure places the images side by side with their distortion figures.
#   nanopos image compare OUT --experiment grating_comparison [--quick]
# Every key is an option of `nanopos image compare` (the command line wins over the file).
description: Grating at 10 and 80 lines/s with FF, hysteresis compensation, DI, MRC and DI+RC
schemes: [feedforward, hysteresis, di, mrc, di_rc]
line_rates: [10.0, 80.0]
sample: grating
pitch: 0.5e-6            # m
step_height: 20.0e-9     # m
seed: 1
y_mode: ramp
