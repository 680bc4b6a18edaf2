"""Navigation filters of coopnav: strapdown INS, error-state EKF core, measurement models.

Contract, stated once for the whole package (DESIGN §3):

- Frames: ``n`` is the local North-East-Down tangent frame anchored at the flight's geodetic
  origin and fixed to the earth (no transport rate); ``e`` ECEF; ``b`` body
  (forward-right-down, origin at the IMU); ``c`` camera (x right, y down, z boresight).
- ``C_ab`` maps b-coordinates to a (``v_a = C_ab @ v_b``); quaternions ``q_ab`` are Hamilton,
  scalar first. Euler angles are 3-2-1, ``C_nb = Rz(yaw) Ry(pitch) Rx(roll)``, in rad.
  The seed paper's ``R_nb`` / ``R_bc`` are our ``C_bn`` / ``C_cb``.
- Names carry frames: ``p_n, v_n`` position/velocity in ``n``; ``w_b`` rates, ``f_b`` specific
  force (body); ``los_c`` unit LOS in the camera; ``rho_n`` relative position in ``n``;
  ``lever_arm_b`` offsets in body axes.
- Units are SI everywhere (m, s, rad, m/s², rad/s); times are float seconds.
- Error state: ``[δp_n, δv_n, δθ_n, δb_g, δb_a, (clock_bias, clock_drift)]`` with the attitude
  error a small rotation in ``n``: ``C_nb = exp(δθ_n) Ĉ_nb``.
- Measurement covariances are ``R``; the error covariance is ``P``.

Modules: :mod:`filters.so3` (rotations), :mod:`filters.ins` (mechanization),
:mod:`filters.errorstate` (error dynamics and the generic EKF), :mod:`filters.measurements`
(measurement types), :mod:`filters.models` (measurement models with analytic Jacobians),
:mod:`filters.consistency` (NEES/NIS). Importing the package imports none of them, so that
``import filters.so3`` stays cheap; ``gtsam`` is used only under ``filters.graph``.
"""
