"""Factor-graph (GTSAM) variant of the chief/deputy and father/son navigation filters.

The only place of the project that imports ``gtsam`` (DESIGN §2). The graph is built from the
same measurement objects (:mod:`filters.measurements`) and the same models as the error-state
EKFs, so that the two estimators see exactly the same data and check each other.

Variables (one set per keyframe ``k``)
--------------------------------------
- ``X(k)`` — ``gtsam.Pose3`` ``(C_nb, p_n)``: body (IMU) attitude and position in the fixed NED
  frame ``n`` of :mod:`filters.ins`;
- ``V(k)`` — velocity ``v_n`` relative to the earth, NED, m/s (a 3-vector);
- ``B(k)`` — ``gtsam.imuBias.ConstantBias`` ``(b_a, b_g)`` (GTSAM's order: accelerometer first);
- son only: ``C(k)`` receiver clock bias and ``D(k)`` clock drift, both ``double`` in **seconds**
  (s and s/s), the units of GTSAM's ``PseudorangeFactorArm``; the EKF's are metres (×c).

Tangent spaces and the EKF error state
--------------------------------------
GTSAM perturbs on the right, in body axes: ``C_nb ← C_nb Exp(ω_b)``, ``p_n ← p_n + C_nb δp_b``
(first order of ``Pose3.retract``), ``v_n ← v_n + δv_n``. The EKF of
:mod:`filters.errorstate` perturbs the attitude on the left, in ``n``: ``C_nb ← Exp(δθ_n) C_nb``.
So ``δθ_n = C_nb ω_b`` and ``δp_n = C_nb δp_b``; :func:`filters.graph.solvers.error_covariance`
maps a GTSAM marginal onto the EKF's 15/17-state covariance (layout order, n-frame, metres),
which is what the results CSV and the NEES use.

Modules: :mod:`filters.graph.factors` (measurement factors, analytic Jacobians),
:mod:`filters.graph.builder` (IMU preintegration, keyframes, priors),
:mod:`filters.graph.solvers` (iSAM2 online, batch Levenberg–Marquardt, marginals, outputs).
"""

from __future__ import annotations

__all__ = ["factors", "builder", "solvers"]
