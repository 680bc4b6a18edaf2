# coopnav template database (see coopnav/templates.py)
format: coopnav-templates
format_version: 1
created_by: coopnav 0.1.0
range_bins_m: [50.0, 60.0, 70.0, 80.0, 90.0, 100.0, 110.0, 120.0, 130.0, 140.0, 150.0, 160.0]
settings: {min_contrast: 0.25, per_bin: 3, margin_px: 4, min_visible_fraction: 0.98, max_ring_cv: 0.15,
  min_separation_s: 5.0, contrast: (median(ring) - mean(darkest quarter of box)) / median(ring)}
sources: [ft1, ft2, ft3]
templates:
- file: r050_00.png
  range_m: 51.6688
  bin_m: [50.0, 60.0]
  width_px: 22
  height_px: 17
  contrast: 0.612903
  ring_cv: 0.01637
  background: sky
  centre_px: [10.822048, 8.055607]
  box_px: [3.5, 3.5, 17.5, 12.5]
  sha256: fb205538c48f476f52a9f54922df4ac70a39e1d3620b29c82fda70e35631b54d
  source: {flight: ft1, folder: ft1, vehicle: chief, target: deputy1, t_ns: 151501169423, seed: 9101}
- file: r060_00.png
  range_m: 65.2655
  bin_m: [60.0, 70.0]
  width_px: 19
  height_px: 16
  contrast: 0.689876
  ring_cv: 0.025222
  background: sky
  centre_px: [9.072526, 7.689927]
  box_px: [3.5, 3.5, 14.5, 11.5]
  sha256: 3d18edc695f0e4224cd0bc900f31a5723a2bb88e8a89ff991641d3a164e8aa99
  source: {flight: ft2, folder: ft2, vehicle: chief, target: deputy1, t_ns: 329501599531, seed: 9202}
- file: r060_01.png
  range_m: 69.7456
  bin_m: [60.0, 70.0]
  width_px: 18
  height_px: 15
  contrast: 0.636029
  ring_cv: 0.017886
  background: sky
  centre_px: [8.178863, 6.831071]
  box_px: [3.5, 3.5, 13.5, 10.5]
  sha256: c4bae9ce9dd9c114d2b55bc58f9121fb2da9e2a5905037612a342acde1d27759
  source: {flight: ft2, folder: ft2, vehicle: chief, target: deputy1, t_ns: 322501670307, seed: 9202}
- file: r060_02.png
  range_m: 61.9556
  bin_m: [60.0, 70.0]
  width_px: 20
  height_px: 16
  contrast: 0.610267
  ring_cv: 0.026314
  background: sky
  centre_px: [9.619576, 7.177357]
  box_px: [3.5, 3.5, 15.5, 11.5]
  sha256: 0211905fd71f00860bdc6bace5a3bd60d7af8aa4ac64fd9efd326c59f0c085ff
  source: {flight: ft1, folder: ft1, vehicle: chief, target: deputy1, t_ns: 84500966732, seed: 9101}
- file: r070_00.png
  range_m: 77.5237
  bin_m: [70.0, 80.0]
  width_px: 16
  height_px: 14
  contrast: 0.662351
  ring_cv: 0.015547
  background: cloud
  centre_px: [7.521641, 5.849704]
  box_px: [3.5, 3.5, 11.5, 9.5]
  sha256: f802ed450dc9de1f9b4718fa1eaec500442eb258238ea660f00d75af65be1387
  source: {flight: ft2, folder: ft2, vehicle: chief, target: deputy1, t_ns: 89500675196, seed: 9202}
- file: r070_01.png
  range_m: 78.0952
  bin_m: [70.0, 80.0]
  width_px: 17
  height_px: 15
  contrast: 0.647737
  ring_cv: 0.057176
  background: sky
  centre_px: [8.365221, 7.063845]
  box_px: [3.5, 3.5, 12.5, 10.5]
  sha256: adce8b7fc5f606350b83dbc7cc64dfbe943141e2092515c6a070fc14a1cde488
  source: {flight: ft1, folder: ft1, vehicle: chief, target: deputy1, t_ns: 289500527831, seed: 9101}
- file: r070_02.png
  range_m: 78.2011
  bin_m: [70.0, 80.0]
  width_px: 17
  height_px: 15
  contrast: 0.623446
  ring_cv: 0.018798
  background: sky
  centre_px: [7.969135, 7.133228]
  box_px: [3.5, 3.5, 12.5, 10.5]
  sha256: 601f78312a57ee704d1ecdc4da88052d74df911b18597204a8d0385b86ef524d
  source: {flight: ft2, folder: ft2, vehicle: chief, target: deputy1, t_ns: 318501684296, seed: 9202}
- file: r080_00.png
  range_m: 87.7739
  bin_m: [80.0, 90.0]
  width_px: 15
  height_px: 14
  contrast: 0.613158
  ring_cv: 0.020357
  background: sky
  centre_px: [6.907976, 6.643752]
  box_px: [3.5, 3.5, 10.5, 9.5]
  sha256: e6f13b47597ab5fe5054bdbd96ed0960bd1bc1173ea8f8d145acd7ede3c3a6ff
  source: {flight: ft1, folder: ft1, vehicle: chief, target: deputy1, t_ns: 296501211944, seed: 9101}
- file: r080_01.png
  range_m: 83.5957
  bin_m: [80.0, 90.0]
  width_px: 17
  height_px: 14
  contrast: 0.602941
  ring_cv: 0.057746
  background: sky
  centre_px: [7.752005, 6.55788]
  box_px: [3.5, 3.5, 12.5, 9.5]
  sha256: 6fbf7345965e38f8e4e42f01ea5373d36c50843ce5a8e4d2a436c967b74886b4
  source: {flight: ft1, folder: ft1, vehicle: chief, target: deputy1, t_ns: 35501113692, seed: 9101}
- file: r080_02.png
  range_m: 80.0425
  bin_m: [80.0, 90.0]
  width_px: 16
  height_px: 14
  contrast: 0.597796
  ring_cv: 0.033522
  background: cloud
  centre_px: [7.411262, 6.31041]
  box_px: [3.5, 3.5, 11.5, 9.5]
  sha256: 33a5fe0e5ce86ab58f54073967564973490dcf46135499a77f517399aa986838
  source: {flight: ft2, folder: ft2, vehicle: chief, target: deputy1, t_ns: 93501090658, seed: 9202}
- file: r090_00.png
  range_m: 96.4894
  bin_m: [90.0, 100.0]
  width_px: 15
  height_px: 13
  contrast: 0.60625
  ring_cv: 0.072405
  background: cloud
  centre_px: [7.195535, 5.709814]
  box_px: [3.5, 3.5, 10.5, 8.5]
  sha256: d91fb7cbe70b98b74525f09d94dba67c9b2fb3d1d241c0e574005de0a11c1930
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 106501052122, seed: 9303}
- file: r090_01.png
  range_m: 92.6881
  bin_m: [90.0, 100.0]
  width_px: 15
  height_px: 14
  contrast: 0.603627
  ring_cv: 0.072321
  background: sky
  centre_px: [6.934361, 6.168548]
  box_px: [3.5, 3.5, 10.5, 9.5]
  sha256: cc3307c663de9ceade158416635268679c18aeb5424be58f64541fa759503f9a
  source: {flight: ft1, folder: ft1, vehicle: chief, target: deputy1, t_ns: 300500740286, seed: 9101}
- file: r090_02.png
  range_m: 91.47
  bin_m: [90.0, 100.0]
  width_px: 16
  height_px: 13
  contrast: 0.597797
  ring_cv: 0.065752
  background: cloud
  centre_px: [7.610196, 5.829132]
  box_px: [3.5, 3.5, 11.5, 8.5]
  sha256: 3d2e8ff58d8b17921cd99780067d00f49e0805986829f28539f41e7b3c133006
  source: {flight: ft2, folder: ft2, vehicle: chief, target: deputy1, t_ns: 206501116128, seed: 9202}
- file: r100_00.png
  range_m: 106.3623
  bin_m: [100.0, 110.0]
  width_px: 15
  height_px: 13
  contrast: 0.618143
  ring_cv: 0.062271
  background: cloud
  centre_px: [6.91044, 5.662482]
  box_px: [3.5, 3.5, 10.5, 8.5]
  sha256: 9b28749cb2c20d8736f55c7c86eabb420fff528bcbc1ad09b4f90908fdd29cbb
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 95500828911, seed: 9303}
- file: r100_01.png
  range_m: 102.6386
  bin_m: [100.0, 110.0]
  width_px: 15
  height_px: 13
  contrast: 0.605405
  ring_cv: 0.057873
  background: cloud
  centre_px: [7.328571, 5.635487]
  box_px: [3.5, 3.5, 10.5, 8.5]
  sha256: 17c745b088b10100e56353ad78ff9a7c35803b267f235aada0f62bba1b224843
  source: {flight: ft2, folder: ft2, vehicle: chief, target: deputy1, t_ns: 114499975046, seed: 9202}
- file: r100_02.png
  range_m: 108.6787
  bin_m: [100.0, 110.0]
  width_px: 14
  height_px: 12
  contrast: 0.582051
  ring_cv: 0.016954
  background: sky
  centre_px: [6.077801, 5.380954]
  box_px: [3.5, 3.5, 9.5, 7.5]
  sha256: 094b06ece17e9a9953de1384d0f409473ca30007e8cea32782124ac3e47d44aa
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 332501301292, seed: 9303}
- file: r110_00.png
  range_m: 110.0657
  bin_m: [110.0, 120.0]
  width_px: 14
  height_px: 12
  contrast: 0.573883
  ring_cv: 0.017497
  background: sky
  centre_px: [6.632829, 5.533935]
  box_px: [3.5, 3.5, 9.5, 7.5]
  sha256: b8ecea849fd9707b2d998f4d4ca428e3024d42ead6f55af9b4567cec689184b0
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 333500877729, seed: 9303}
- file: r110_01.png
  range_m: 119.7538
  bin_m: [110.0, 120.0]
  width_px: 14
  height_px: 12
  contrast: 0.570635
  ring_cv: 0.094782
  background: cloud
  centre_px: [6.741425, 5.61838]
  box_px: [3.5, 3.5, 9.5, 7.5]
  sha256: 7e036195585ca1bcc4e15927f7a10cdb1d6989d2672d8600aa3c5f7f60ef0aed
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 225500175379, seed: 9303}
- file: r110_02.png
  range_m: 110.2235
  bin_m: [110.0, 120.0]
  width_px: 15
  height_px: 13
  contrast: 0.53683
  ring_cv: 0.0577
  background: cloud
  centre_px: [6.759084, 6.051528]
  box_px: [3.5, 3.5, 10.5, 8.5]
  sha256: 56208adaa1c7e4f89774e23ae84290ed45aadc7382129ce7cb9e45cf692c7a0a
  source: {flight: ft2, folder: ft2, vehicle: chief, target: deputy1, t_ns: 68500985404, seed: 9202}
- file: r120_00.png
  range_m: 122.1773
  bin_m: [120.0, 130.0]
  width_px: 14
  height_px: 12
  contrast: 0.596531
  ring_cv: 0.054672
  background: cloud
  centre_px: [6.664312, 5.161963]
  box_px: [3.5, 3.5, 9.5, 7.5]
  sha256: ceb88271ab3368874f0b966c0f90442e28b1531f6cf64913e20f51d562716203
  source: {flight: ft2, folder: ft2, vehicle: chief, target: deputy1, t_ns: 261501097273, seed: 9202}
- file: r120_01.png
  range_m: 122.4923
  bin_m: [120.0, 130.0]
  width_px: 13
  height_px: 12
  contrast: 0.538071
  ring_cv: 0.025489
  background: sky
  centre_px: [6.008764, 5.646246]
  box_px: [3.5, 3.5, 8.5, 7.5]
  sha256: 0c767cd083b4e6c830fbe6f4c1e9107a59bd020dc07917f234a8080ebc6b964c
  source: {flight: ft1, folder: ft1, vehicle: chief, target: deputy1, t_ns: 121500783586, seed: 9101}
- file: r120_02.png
  range_m: 120.3133
  bin_m: [120.0, 130.0]
  width_px: 14
  height_px: 12
  contrast: 0.52056
  ring_cv: 0.102359
  background: cloud
  centre_px: [6.560908, 5.461205]
  box_px: [3.5, 3.5, 9.5, 7.5]
  sha256: f61a23db26e7e221a20688f6186a9f902b463eb2955376cc3b2a57ea8c77aa69
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 226501690039, seed: 9303}
- file: r130_00.png
  range_m: 130.5078
  bin_m: [130.0, 140.0]
  width_px: 14
  height_px: 12
  contrast: 0.548387
  ring_cv: 0.063819
  background: cloud
  centre_px: [6.827147, 5.397995]
  box_px: [3.5, 3.5, 9.5, 7.5]
  sha256: 91d37a9298da4895ae09c82800891b5a1ff69d5209091b819372f68fe1925aa3
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 234500789941, seed: 9303}
- file: r130_01.png
  range_m: 131.3793
  bin_m: [130.0, 140.0]
  width_px: 14
  height_px: 12
  contrast: 0.490431
  ring_cv: 0.016039
  background: sky
  centre_px: [6.091995, 5.472457]
  box_px: [3.5, 3.5, 9.5, 7.5]
  sha256: fff3fd0351d7004eb092eca3ea672ed8ca2ce9c826cae62c61332108a3b3bd39
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 142501075030, seed: 9303}
- file: r130_02.png
  range_m: 132.5336
  bin_m: [130.0, 140.0]
  width_px: 13
  height_px: 13
  contrast: 0.468493
  ring_cv: 0.087852
  background: cloud
  centre_px: [6.345608, 5.846059]
  box_px: [3.5, 3.5, 8.5, 8.5]
  sha256: 8d282393ac932d884c2bf1795a66a9f5c58fadbc73585318f240038f7fb28425
  source: {flight: ft2, folder: ft2, vehicle: chief, target: deputy1, t_ns: 252500806059, seed: 9202}
- file: r140_00.png
  range_m: 149.7447
  bin_m: [140.0, 150.0]
  width_px: 13
  height_px: 11
  contrast: 0.524625
  ring_cv: 0.043762
  background: cloud
  centre_px: [5.957352, 4.969955]
  box_px: [3.5, 3.5, 8.5, 6.5]
  sha256: 61577d68d9f4b0135ad857f12e8aa426976f99e86e2cf9c3d2825b6fd3cbeaab
  source: {flight: ft2, folder: ft2, vehicle: chief, target: deputy1, t_ns: 48502251793, seed: 9202}
- file: r140_01.png
  range_m: 142.1395
  bin_m: [140.0, 150.0]
  width_px: 13
  height_px: 12
  contrast: 0.498095
  ring_cv: 0.014642
  background: sky
  centre_px: [5.71611, 5.648139]
  box_px: [3.5, 3.5, 8.5, 7.5]
  sha256: 041025b38b98f0bc17ffb6296a4caf3dc6030dce3a5584978f95aa098b1ce987
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 147500059117, seed: 9303}
- file: r140_02.png
  range_m: 148.6021
  bin_m: [140.0, 150.0]
  width_px: 12
  height_px: 12
  contrast: 0.473799
  ring_cv: 0.071623
  background: cloud
  centre_px: [5.450258, 5.493836]
  box_px: [3.5, 3.5, 7.5, 7.5]
  sha256: 61fc8b7eb75c683a4221cddce888051422a726a7c6c16e3ca00be3af282dc811
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 245501262794, seed: 9303}
- file: r150_00.png
  range_m: 154.5838
  bin_m: [150.0, 160.0]
  width_px: 13
  height_px: 11
  contrast: 0.532909
  ring_cv: 0.018475
  background: cloud
  centre_px: [6.163795, 5.091983]
  box_px: [3.5, 3.5, 8.5, 6.5]
  sha256: 12f73a4b33990740112b96d2f4e0466ed5bba8fa67614f4f62519647ef929a54
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 161500978936, seed: 9303}
- file: r150_01.png
  range_m: 153.0244
  bin_m: [150.0, 160.0]
  width_px: 12
  height_px: 12
  contrast: 0.494813
  ring_cv: 0.072927
  background: cloud
  centre_px: [5.565053, 5.357935]
  box_px: [3.5, 3.5, 7.5, 7.5]
  sha256: 5d995f18c5e2e44ee0c8ec4b6e71059681853a1fa1130c45826cf1bd832e0b78
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 174500034547, seed: 9303}
- file: r150_02.png
  range_m: 150.7119
  bin_m: [150.0, 160.0]
  width_px: 13
  height_px: 12
  contrast: 0.474178
  ring_cv: 0.022659
  background: sky
  centre_px: [5.896903, 5.294131]
  box_px: [3.5, 3.5, 8.5, 7.5]
  sha256: be62c4aab45758369491f1ecd0f77b279bdfe2239314250019a5e451ffca766c
  source: {flight: ft3, folder: ft3, vehicle: chief, target: deputy1, t_ns: 153502300216, seed: 9303}
