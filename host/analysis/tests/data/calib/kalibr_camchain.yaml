cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.0035000000000000001, 0.0241, -0.030099999999999998, 0.011900000000000001]
  distortion_model: equidistant
  intrinsics: [458.60000000000002, 457.30000000000001, 367.19999999999999, 248.40000000000001]
  resolution: [752, 480]
  rostopic: /cam0/image_raw
cam1:
  T_cn_cnm1:
  - [0.9999, -0.0097, 0.0101, -0.1101]
  - [0.0097, 0.9999, -0.0010, 0.0004]
  - [-0.0101, 0.0011, 0.9999, -0.0008]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [0]
  camera_model: pinhole
  distortion_coeffs: [-0.28, 0.07, 0.0002, 0.00002]
  distortion_model: radtan
  intrinsics: [457.5, 456.1, 379.9, 255.2]
  resolution: [752, 480]
  rostopic: /cam1/image_raw
