%YAML:1.0
---
image_width: 382
image_height: 288
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 3.8e+02, 0., 1.905e+02, 0., 3.81e+02,
       1.435e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -2.1e-01, 1.2e-01, 1.e-03, -5.e-04, -2.e-02 ]
