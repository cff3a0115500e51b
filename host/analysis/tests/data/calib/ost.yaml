image_width: 1280
image_height: 720
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [912.5, 0, 641.29999999999995, 0, 911.89999999999998, 358.80000000000001, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.081000000000000003, -0.17299999999999999, 0.0011999999999999999, 0.00080000000000000004, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [912.5, 0, 641.29999999999995, 0, 0, 0, 911.89999999999998, 358.80000000000001, 0, 0, 0, 1, 0]
