# ft1-2dep — ft1 with a second deputy: the chief's camera sees two deputies at clearly different
# azimuths (about 24 deg apart, both inside the 41 deg field of view), so the LOS pair constrains
# all three attitude axes at once. Used by the chief/deputy filter's acceptance.
# Copy and edit this file to make your own scenario; every key is documented in docs/scenarios.md.
name: ft1-2dep
description: "ft1 with two deputies about 24 degrees apart in azimuth"
seed: 1201
duration_s: 398.5
origin: {lat_deg: 40.8520, lon_deg: 14.2681, h_m: 120.0}
gps_start: {week: 2300, tow_s: 370800.0}

vehicles:
  - name: chief
    role: chief
    sensors: [imu0, mag0, baro0, ahrs0, gnss0, cam0]
    targets: [deputy1, deputy2]
    gnss_antenna_b: [0.0, 0.0, -0.10]
    # ADIS16448 (the EuRoC IMU) with the bias drifts of its datasheet (in-run stability 14.5 deg/h
    # and 0.25 mg ~ 1.0e-5 rad/s^2/sqrt(Hz) and 3.5e-4 m/s^3/sqrt(Hz) over 100 s) instead of
    # EuRoC's Kalibr figures (2x and 9x those); docs/scenarios.md "IMU grade".
    imu: {rate_hz: 100, gyroscope_random_walk: 1.0e-5, accelerometer_random_walk: 3.5e-4}
    mag: {heading_error_deg: 4.0}
    ahrs: {heading_bias_deg: 17.0, heading_bias_sigma_deg: 3.0, heading_sigma_deg: 13.0,
           heading_tau_s: 60.0, tilt_sigma_deg: 0.9, tilt_tau_s: 15.0, noise_deg: 0.35}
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
      jitter_sigma_m: [0.063, 0.063, 0.04]
      jitter_knot_s: 1.0
      yaw:
        mode: track
        target: [deputy1, deputy2]
        wander_sigma_deg: 2.2
        wander_knot_s: 1.2
        turns: {count: 6, duration_s: 5.6, first_s: 25.0, end_margin_s: 15.0}

  - name: deputy1
    role: deputy
    sensors: [imu0, gnss0]
    gnss_antenna_b: [0.0, 0.0, -0.12]
    motion:
      type: relative
      to: chief
      range: {mean_m: 84.2, sigma_m: 18.0, knot_s: 25.0, min_m: 53.0, max_m: 153.0, exact: true}
      azimuth: {mean_deg: 0.0, sigma_deg: 35.0, knot_s: 40.0}
      # 5 deg above the chief (~7 m at 84 m): the vertical separation of cooperative flights,
      # and the paper's FT1 background (sky, clouds; docs/renderer.md "Target elevation")
      elevation: {mean_deg: 5.0, sigma_deg: 2.0, knot_s: 15.0}
      jitter_sigma_m: [0.15, 0.15, 0.1]
      jitter_knot_s: 1.5
      yaw: {mode: random, sigma_deg: 40.0, knot_s: 60.0}

  - name: deputy2
    role: deputy
    sensors: [imu0, gnss0]
    gnss_antenna_b: [0.0, 0.0, -0.12]
    motion:
      type: relative
      to: chief
      range: {mean_m: 95.0, sigma_m: 15.0, knot_s: 30.0, min_m: 55.0, max_m: 150.0, exact: true}
      azimuth: {follow: deputy1, offset_deg: 24.0}
      # 2 deg below deputy1 (as before): the two deputies never share a height
      elevation: {mean_deg: 3.0, sigma_deg: 2.0, knot_s: 15.0}
      jitter_sigma_m: [0.15, 0.15, 0.1]
      jitter_knot_s: 1.5
      yaw: {mode: random, sigma_deg: 40.0, knot_s: 60.0}

link: {rate_hz: 1.0, latency_s: 0.05, latency_jitter_s: 0.01, drop_prob: 0.0}

# Renderer settings (coopnav.sim.render.SceneConfig; docs/renderer.md): as ft1.
camera_scene: {sun_azimuth_deg: 135.0, sun_elevation_deg: 38.0, cloud_cover: 0.30, wisp_cover: 0.06}
