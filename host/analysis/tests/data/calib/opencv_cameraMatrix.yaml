%YAML 1.2
---
image_width: 320
image_height: 240
cameraMatrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 265.19999999999999, 0., 160.90000000000001, 0., 265., 119.3,
       0., 0., 1. ]
dist_coeffs: !!opencv-matrix
   rows: 1
   cols: 4
   dt: d
   data: [ -0.31, 0.089999999999999997, 0.0020999999999999999,
       -0.0012999999999999999 ]
