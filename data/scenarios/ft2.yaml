# ft2 — the seed paper's flight test 2 (its Table 2): a chief (the tracker, with the camera) and
# one deputy (the target), 1 Hz camera, 361 frames, range 105.9 ± 19.5 m, seven 360° turns,
# more aggressive vertical dynamics (its Table 3: detection v-prediction error std 67 px).
# Copy and edit this file to make your own scenario; every key is documented in docs/scenarios.md.
name: ft2
description: "Paper flight test 2: chief + one deputy, range 106 +/- 20 m, seven 360-degree turns"
seed: 2002
duration_s: 361.5
origin: {lat_deg: 40.8520, lon_deg: 14.2681, h_m: 120.0}
gps_start: {week: 2300, tow_s: 370800.0}

vehicles:
  - name: chief
    role: chief
    sensors: [imu0, mag0, baro0, ahrs0, gnss0, cam0]
    targets: [deputy1]
    gnss_antenna_b: [0.0, 0.0, -0.10]
    # ADIS16448 (the EuRoC IMU) with the bias drifts of its datasheet (in-run stability 14.5 deg/h
    # and 0.25 mg ~ 1.0e-5 rad/s^2/sqrt(Hz) and 3.5e-4 m/s^3/sqrt(Hz) over 100 s) instead of
    # EuRoC's Kalibr figures (2x and 9x those); docs/scenarios.md "IMU grade".
    imu: {rate_hz: 100, gyroscope_random_walk: 1.0e-5, accelerometer_random_walk: 3.5e-4}
    mag: {heading_error_deg: 4.0}
    ahrs: {heading_bias_deg: 19.0, heading_bias_sigma_deg: 3.0, heading_sigma_deg: 18.0,
           heading_tau_s: 80.0, tilt_sigma_deg: 2.6, tilt_tau_s: 10.0, noise_deg: 0.35}
    camera:
      rate_hz: 1.0
      mount_rpy_deg: [0.0, 0.0, 0.0]
      misalignment_sigma_deg: 0.02
      time_offset_s: 0.001
      jitter_s: 0.0005
      intrinsics: [1000.0, 1000.0, 375.5, 239.5]
      distortion: [-0.12, 0.08, 0.0003, -0.0002]
      resolution: [752, 480]
    motion:
      type: free
      center_n: [0.0, 0.0, -35.0]
      wander_sigma_m: [25.0, 25.0, 3.0]
      wander_knot_s: 30.0
      jitter_sigma_m: [0.065, 0.065, 0.05]
      jitter_knot_s: 1.0
      yaw:
        mode: track
        target: deputy1
        wander_sigma_deg: 1.55
        wander_knot_s: 1.2
        turns: {count: 7, duration_s: 9.6, first_s: 25.0, end_margin_s: 15.0}

  - name: deputy1
    role: deputy
    sensors: [imu0, gnss0]
    gnss_antenna_b: [0.0, 0.0, -0.12]
    motion:
      type: relative
      to: chief
      range: {mean_m: 105.9, sigma_m: 20.5, knot_s: 25.0, min_m: 53.0, max_m: 153.0, exact: true}
      azimuth: {mean_deg: 0.0, sigma_deg: 25.0, knot_s: 45.0}
      # 3 deg ~ 6 m above the chief (separation), at/below its height ~10 % of the time: ~15 % terrain (docs/renderer.md)
      elevation: {mean_deg: 3.0, sigma_deg: 3.0, knot_s: 10.0}
      jitter_sigma_m: [0.15, 0.15, 0.1]
      jitter_knot_s: 1.5
      yaw: {mode: random, sigma_deg: 40.0, knot_s: 60.0}

link: {rate_hz: 1.0, latency_s: 0.05, latency_jitter_s: 0.01, drop_prob: 0.0}

# Renderer settings (coopnav.sim.render.SceneConfig; docs/renderer.md): lower sun in the west,
# more clouds and wisps: more frequent background changes than ft1 (the paper's Section 5.3).
camera_scene: {sun_azimuth_deg: 250.0, sun_elevation_deg: 22.0, cloud_cover: 0.45, wisp_cover: 0.10}
