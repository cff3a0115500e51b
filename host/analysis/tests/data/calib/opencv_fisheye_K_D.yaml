%YAML 1.2
---
image_width: 1024
image_height: 768
K: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 285.69999999999999, 0., 511.19999999999999, 0.,
       285.89999999999998, 384.60000000000002, 0., 0., 1. ]
distortion_model: equidistant
D: !!opencv-matrix
   rows: 1
   cols: 4
   dt: d
   data: [ -0.0123, 0.045100000000000001, -0.043200000000000002, 0.0117 ]
