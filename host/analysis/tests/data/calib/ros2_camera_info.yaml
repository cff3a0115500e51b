header:
  stamp:
    sec: 1718000000
    nanosec: 5000
  frame_id: thermal_optical
height: 288
width: 382
distortion_model: plumb_bob
d:
- -0.20999999999999999
- 0.12
- 0.001
- -0.00050000000000000001
- -0.02
k:
- 380.39999999999998
- 0
- 190.19999999999999
- 0
- 381.10000000000002
- 143.90000000000001
- 0
- 0
- 1
r:
- 1
- 0
- 0
- 0
- 1
- 0
- 0
- 0
- 1
p:
- 380.39999999999998
- 0
- 190.19999999999999
- 0
- 0
- 381.10000000000002
- 143.90000000000001
- 0
- 0
- 0
- 1
- 0
binning_x: 0
binning_y: 0
roi:
  x_offset: 0
  y_offset: 0
  height: 0
  width: 0
  do_rectify: false
---
header:
  stamp:
    sec: 1718000000
    nanosec: 40005000
  frame_id: thermal_optical
height: 288
width: 382
distortion_model: plumb_bob
d:
- -0.20999999999999999
- 0.12
- 0.001
- -0.00050000000000000001
- -0.02
k:
- 380.39999999999998
- 0
- 190.19999999999999
- 0
- 381.10000000000002
- 143.90000000000001
- 0
- 0
- 1
r:
- 1
- 0
- 0
- 0
- 1
- 0
- 0
- 0
- 1
p:
- 380.39999999999998
- 0
- 190.19999999999999
- 0
- 0
- 381.10000000000002
- 143.90000000000001
- 0
- 0
- 0
- 1
- 0
binning_x: 0
binning_y: 0
roi:
  x_offset: 0
  y_offset: 0
  height: 0
  width: 0
  do_rectify: false
---
