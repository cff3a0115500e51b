%YAML 1.2
---
image_width: 640
image_height: 512
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 512.29999999999995, 0., 318.10000000000002, 0.,
       512.89999999999998, 257.39999999999998, 0., 0., 1. ]
distortion_model: rational_polynomial
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 8
   dt: d
   data: [ 1.9199999999999999, 0.60999999999999999,
       -0.0011000000000000001, 0.00069999999999999999,
       0.012999999999999999, 2.3100000000000001, 1.1200000000000001,
       0.089999999999999997 ]
