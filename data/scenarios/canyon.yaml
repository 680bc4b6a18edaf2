# canyon — architecture 2 (father/son): a son UAV flies 5 min along a narrow canyon whose walls
# leave it 0-3 GPS satellites most of the time, and a father UAV 50-150 m away above the walls
# with full sky coverage broadcasts its GNSS position over a data link. The son's camera, tilted
# up 30 deg, looks at the father (son -> father LOS).
name: canyon
description: "Father/son: son below 53 m canyon walls (0-3 satellites), father above them"
seed: 4004
duration_s: 300.5
origin: {lat_deg: 40.8330, lon_deg: 14.2400, h_m: 35.0}   # NED origin on the canyon floor
gps_start: {week: 2300, tow_s: 432000.0}

# The canyon: a straight street of width_m between two walls of wall_height_m above the
# ground (= the origin height), its axis along axis_azimuth_deg, centreline through the origin.
canyon: {width_m: 20.0, wall_height_m: 53.0, axis_azimuth_deg: 0.0}

vehicles:
  - name: son
    role: son
    sensors: [imu0, mag0, baro0, ahrs0, gnss0, cam0]
    targets: [father]
    gnss_antenna_b: [0.0, 0.0, -0.10]
    gnss: {mask: canyon, multipath_scale: 2.0}
    imu: {rate_hz: 100}
    mag: {heading_error_deg: 6.0}
    ahrs: {heading_bias_deg: 8.0, heading_bias_sigma_deg: 4.0, heading_sigma_deg: 6.0,
           heading_tau_s: 40.0, tilt_sigma_deg: 0.9, tilt_tau_s: 15.0, noise_deg: 0.3}
    camera:
      rate_hz: 1.0
      mount_rpy_deg: [0.0, 37.0, 0.0]
      misalignment_sigma_deg: 0.02
      time_offset_s: 0.001
      jitter_s: 0.0005
      intrinsics: [1000.0, 1000.0, 375.5, 239.5]
      distortion: [-0.12, 0.08, 0.0003, -0.0002]
      resolution: [752, 480]
    motion:
      type: free
      center_n: [-75.0, 0.0, -15.0]      # 15 m above the canyon floor
      drift_v_n: [0.5, 0.0, 0.0]         # 150 m up the canyon in 5 min
      wander_sigma_m: [8.0, 1.5, 1.0]
      wander_knot_s: 30.0
      jitter_sigma_m: [0.05, 0.05, 0.03]
      jitter_knot_s: 1.0
      yaw: {mode: track, target: father, wander_sigma_deg: 1.5, wander_knot_s: 1.5}

  - name: father
    role: father
    sensors: [imu0, gnss0]
    gnss_antenna_b: [0.0, 0.0, -0.12]
    gnss: {mask: elevation}
    motion:
      type: relative
      to: son
      horizontal_range: {mean_m: 80.0, sigma_m: 18.0, knot_s: 40.0, min_m: 45.0, max_m: 130.0}
      azimuth: {mean_deg: 0.0, sigma_deg: 8.0, knot_s: 40.0}
      down: {mean_m: -75.0, sigma_m: 3.0, knot_s: 30.0}   # 75 m above the floor, 22 m above the walls
      jitter_sigma_m: [0.1, 0.1, 0.05]
      jitter_knot_s: 1.5
      yaw: {mode: random, sigma_deg: 30.0, knot_s: 60.0}

link: {rate_hz: 1.0, latency_s: 0.05, latency_jitter_s: 0.01, drop_prob: 0.0}

# Renderer settings (coopnav.sim.render.SceneConfig; docs/renderer.md): the son looks up at the
# father against the sky; midday sun.
camera_scene: {sun_azimuth_deg: 180.0, sun_elevation_deg: 55.0, cloud_cover: 0.30, wisp_cover: 0.04}
