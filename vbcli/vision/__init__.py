"""Vision: find the target in camera frames and turn it into an AOI timeline.

``detectors`` (the ``DETECTORS`` registry: sign, aruco, template, face, yolo),
``bearing`` (pixels -> AOI through intrinsics, distortion and mount),
``tracker`` (target selection and a constant-velocity Kalman filter on the
bearing), ``pipeline`` (a take's frames -> timeline, in parallel; evaluation
against ground truth), ``plot``, ``servo`` (the simulator's head servo).
Rendered frames and takes with known target bearings, for the tests and
benchmarks, are ``tests/vision/testframes.py``.
"""
