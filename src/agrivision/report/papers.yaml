# The papers' figures beside the metrics of our experiments, and the goals the issues set.
# One entry per experiment (the module name in agrivision.experiments, metrics.json's
# "experiment"). Numbers as docs/experiments.md quotes them; `scale` turns our stored unit into
# the shown one (metres to centimetres: 100). A paper figure of null: the paper has none.
papers:
  bakken2021:
    cite: Bakken et al. 2021
    title: Robot-supervised Learning of Crop Row Segmentation (ICRA 2021)
    package: agrivision.rowfollow
  matsuzaki2018:
    cite: Matsuzaki et al. 2018
    title: 3D Semantic Mapping in Greenhouses for Agricultural Mobile Robots with Robust Object Recognition using Robots' Trajectory (SMC 2018)
    package: agrivision.mapping
  baweja2017:
    cite: Baweja et al. 2017
    title: "StalkNet: A Deep Learning Pipeline for High-Throughput Measurement of Plant Stalk Count and Stalk Width (FSR 2017)"
    package: agrivision.stalks
  halmetschlager:
    cite: Halmetschlager et al.
    title: Probabilistic Near Infrared and Depth Based Crop Line Identification
    package: agrivision.croplines

experiments:
  label_quality:
    paper: bakken2021
    title: "Table I: automatic labels against the truth"
    command: agrivision experiment label-quality --out DIR
    rows:
      - {key: straight.with_gnss.miou, what: "mIoU, straight drive, labels with GNSS", paper: 0.78, goal: {op: ">=", target: 0.95}}
      - {key: straight.without_gnss.miou, what: "mIoU, straight drive, labels without GNSS", paper: 0.80}
      - {key: slalom.with_gnss.miou, what: "mIoU, slalom, labels with GNSS", paper: 0.79, goal: {op: ">=", target: 0.95}}
      - {key: slalom.without_gnss.miou, what: "mIoU, slalom, labels without GNSS", paper: 0.51}
      - {key: slalom.with_gnss_smoothed.miou, what: "mIoU, slalom, GNSS smoothed over 2 s (ours)"}
      - {key: hills.with_gnss.miou, what: "mIoU, curved rows on rolling terrain, with GNSS (ours)"}
      - {key: straight.with_gnss_fused.miou, what: "mIoU, straight, GNSS + heading + odometry fused, RTS smoother (ours)", goal: {op: ">=", target: 0.95}}
      - {key: slalom.with_gnss_fused.miou, what: "mIoU, slalom, fused label poses (ours)", goal: {op: ">=", target: 0.95}}
      - {key: straight.with_gnss_fused_rows.miou, what: "mIoU, straight, fused poses + neighbouring rows in the row fit (ours)", goal: {op: ">=", target: 0.95}}
      - {key: slalom.with_gnss_fused_rows.miou, what: "mIoU, slalom, fused poses + neighbouring rows in the row fit (ours)", goal: {op: ">=", target: 0.95}}
      - {key: hills.with_gnss_fused_rows_terrain.miou, what: "mIoU, hills, labels laid on the surveyed terrain (ours)", goal: {op: ">=", target: 0.93}}
      - {key: slalom.with_gnss_fused.gnss_lateral_mae_m, what: "GNSS pose lateral MAE, fused (ours)", unit: m, goal: {op: "<=", target: 0.005}}
      - {key: slalom.with_gnss_fused_rows.lateral_mae_m, what: "label pose lateral MAE vs the row, fused + neighbouring rows (ours)", unit: m, goal: {op: "<=", target: 0.005}}
  guidance_labels:
    paper: bakken2021
    title: "Table III: heading and lateral offset from masks (no CNN)"
    command: agrivision experiment guidance-labels --out DIR
    rows:
      - {key: gt_masks.yaw_mae_deg, what: "yaw MAE, ground-truth masks", unit: deg, paper: 0.6, goal: {op: "<=", target: 0.5}}
      - {key: gt_masks.lateral_mae_m, what: "lateral MAE, ground-truth masks", unit: cm, scale: 100, paper: 4.8, goal: {op: "<=", target: 1.0}}
      - {key: auto_labels.yaw_mae_deg, what: "yaw MAE, automatic labels", unit: deg, paper: 0.1}
      - {key: auto_labels.lateral_mae_m, what: "lateral MAE, automatic labels", unit: cm, scale: 100, paper: 0.6}
      - {key: gt_masks_visible.yaw_mae_deg, what: "yaw MAE, masks of every leaf outline (ours)", unit: deg}
  segmentation:
    paper: bakken2021
    title: "Table II: the CNN trained on automatic labels"
    command: agrivision experiment segmentation --out DIR
    rows:
      - {key: gt_labels.fw_iou, what: "test fwIoU, trained on ground-truth labels", paper: 0.93}
      - {key: auto_labels.fw_iou, what: "test fwIoU, trained on automatic labels with GNSS", paper: 0.88, goal: {op: ">=", target: 0.93}}
      - {key: without_gnss_labels.fw_iou, what: "test fwIoU, trained on labels without GNSS", paper: 0.53}
      - {key: training_labels.fw_iou, what: "fwIoU of the automatic training labels themselves", paper: 0.79}
  sim_to_real:
    paper: bakken2021
    title: "Sim-to-real: the row CNN trained on randomised simulated automatic labels, on real photos"
    command: agrivision experiment sim-to-real --out DIR
    rows:
      - {key: strawberry.fw_iou, what: "fwIoU on the authors' slalom.png vs its automatic label", goal: {op: ">=", target: 0.85}}
      - {key: strawberry.baseline.fw_iou, what: "the same, Excess Green + Otsu (no network)"}
      - {key: strawberry_finetuned.fw_iou, what: "the same after fine-tuning on straight.png (--finetune-epochs)"}
      - {key: crdld.right_row_fraction, what: "CRDLD: share of photos with the central row found", unit: "%", scale: 100, goal: {op: ">=", target: 90}}
      - {key: crdld.angle_deg_median, what: "CRDLD: median angle error of the central row", unit: deg, goal: {op: "<=", target: 2}}
      - {key: crdld.baseline.right_row_fraction, what: "CRDLD: the image-space detector (baseline)", unit: "%", scale: 100}
      - {key: maize.inside_fraction, what: "maize: followed row inside the near box", unit: "%", scale: 100, goal: {op: ">=", target: 90}}
      - {key: maize.baseline.inside_fraction, what: "maize: the image-space detector (baseline)", unit: "%", scale: 100}
  guidance_predicted:
    paper: bakken2021
    title: "Table III: heading and lateral offset from the CNN's masks"
    command: agrivision experiment guidance-predicted --out DIR
    rows:
      - {key: predicted.yaw_mae_deg, what: "yaw MAE, CNN masks", unit: deg, paper: 1.6, goal: {op: "<=", target: 0.8}}
      - {key: predicted.lateral_mae_m, what: "lateral MAE, CNN masks", unit: cm, scale: 100, paper: 4.6, goal: {op: "<=", target: 2.0}}
  closed_loop:
    paper: bakken2021
    title: "Closed-loop row following in the simulator (beyond the paper)"
    command: agrivision experiment closed-loop --out DIR
    rows:
      - {key: cross_track_rms_m, what: "cross-track RMS", unit: cm, scale: 100, goal: {op: "<=", target: 3.0}}
      - {key: after_settling.cross_track_rms_m, what: "cross-track RMS after the first 5 m", unit: cm, scale: 100}
      - {key: cross_track_max_m, what: "cross-track maximum", unit: cm, scale: 100}
      - {key: heading_rms_deg, what: "heading RMS", unit: deg}
      - {key: no_estimate_frames, what: "frames without an estimate"}
  semantic_map:
    paper: matsuzaki2018
    title: "End to end in a simulated greenhouse: SLAM poses, learned labels, traversal refinement, planning"
    command: agrivision experiment semantic-map --out DIR
    rows:
      - {key: traversed.changed_share, what: "traversed voxels whose label the refinement changes (Table III)", paper: 0.193}
      - {key: traversed.plant_corrected_share, what: "mislabelled traversed plant voxels that end tree (SLAM, argmax)", goal: {op: ">=", target: 0.8}}
      - {key: soft.traversed.plant_corrected_share, what: "the same with soft labels (Sec. VI)", goal: {op: ">=", target: 0.8}}
      - {key: traversed.structure_flipped, what: "truly-structure traversed voxels flipped to tree", goal: {op: "<=", target: 0}}
      - {key: main.traversed.mean_probability_before.tree, what: "mean P(tree) of traversed voxels before (Table IV)", paper: 0.545}
      - {key: main.traversed.mean_probability_after.tree, what: "mean P(tree) of traversed voxels after (Table IV)", paper: 0.625}
      - {key: ate_share_of_distance, what: "ATE of the SLAM poses, share of the distance driven", goal: {op: "<=", target: 0.02}}
      - {key: planning.solved_share, what: "plant-only routes solved by our planner", goal: {op: ">=", target: 0.95}}
      - {key: planning.occupancy_solved_share, what: "the same, plain occupancy planner (baseline)"}
      - {key: planning.paths_through_structure, what: "planned paths through structure", goal: {op: "<=", target: 0}}
      - {key: true_poses.planning.solved_share, what: "plant-only routes solved on the true-pose map (reference)"}
      - {key: true_poses.accuracy_after, what: "map voxels right, true poses and the network (reference)"}
  rgbd_odometry:
    paper: matsuzaki2018
    title: "RGB-D SLAM on real frames (TUM fr1_rpy, 7-Scenes redkitchen, slambook)"
    command: agrivision experiment rgbd-odometry --out DIR
    rows:
      - {key: tum_fr1_rpy.ate_rmse_m, what: "TUM fr1_rpy ATE, ours (pose graph)", unit: cm, scale: 100, goal: {op: "<=", target: 3}}
      - {key: tum_fr1_rpy.open3d_ate_rmse_m, what: "TUM fr1_rpy ATE, Open3D chained odometry", unit: cm, scale: 100}
      - {key: sevenscenes_redkitchen.ate_rmse_m, what: "7-Scenes redkitchen ATE, ours", unit: cm, scale: 100, goal: {op: "<=", target: 3}}
      - {key: sevenscenes_redkitchen.open3d_ate_rmse_m, what: "7-Scenes redkitchen ATE, Open3D chained odometry", unit: cm, scale: 100}
      - {key: pnp.translation_error_m_mean, what: "slambook pairs: mean translation error (ORB + PnP)", unit: cm, scale: 100}
  stalknet:
    paper: baweja2017
    title: "StalkNet end to end: count and width from stereo images"
    command: agrivision experiment stalknet --out DIR
    rows:
      - {key: count.r2, what: "count per range, R^2", paper: 0.88, goal: {op: ">=", target: 0.95}}
      - {key: count.mae, what: "count per range, MAE", unit: stalks}
      - {key: width.mae_mm, what: "width MAE at 12 in, the networks' masks", unit: mm, paper: 2.76, goal: {op: "<=", target: 1.0}}
      - {key: width.bias_mm, what: "width bias at 12 in", unit: mm}
      - {key: detection.ap50, what: "detection AP50", goal: {op: ">=", target: 0.9}}
      - {key: seconds_per_image, what: "seconds per image pair (ONNX Runtime, test images)", unit: s, paper: 0.43}
      - {key: ablation.unrotated.count.r2, what: "count R^2, unrotated detector (ablation)"}
      - {key: ablation.whole_image_fcn.width.mae_mm, what: "width MAE, whole-image FCN (ablation)", unit: mm}
      - {key: ablation.exact_masks.width.mae_mm, what: "width MAE, the renderer's masks (ablation)", unit: mm}
      - {key: ablation.no_merge.count.r2, what: "count R^2 without multi-view merging (ablation)"}
  stalk_width:
    paper: baweja2017
    title: "StalkNet's width back end on the renderer's masks"
    command: agrivision experiment stalk-width --out DIR
    rows:
      - {key: sgbm.mae_mm, what: "width MAE with SGBM depth", unit: mm, paper: 2.76}
      - {key: true_depth.mae_mm, what: "width MAE with the true depth", unit: mm}
      - {key: measured, what: "stalks measured"}
  middlebury:
    paper: baweja2017
    title: "SGBM on the real Middlebury Aloe pair"
    command: agrivision experiment middlebury --out DIR
    rows:
      - {key: full.bad_2px, what: "share of pixels off by more than 2 px, full size"}
      - {key: full.median_abs_error_px, what: "median disparity error, full size", unit: px}
      - {key: full.density, what: "share of pixels with a disparity, full size"}
  crop_lines:
    paper: halmetschlager
    title: "Table 1: crop-line detection rates on simulated fields"
    command: agrivision experiment crop-lines --out DIR
    rows:
      - {key: detection_rate.carrot.ransac.all, what: "carrot, RANSAC", unit: "%", paper: 94.4}
      - {key: detection_rate.carrot.pf.all, what: "carrot, particle filter", unit: "%", paper: 97.7, goal: {op: ">=", target: 98}}
      - {key: detection_rate.onion.pf.all, what: "onion (separated), particle filter", unit: "%", paper: 95.6, goal: {op: ">=", target: 98}}
      - {key: detection_rate.radish.pf.all, what: "radish (separated), particle filter", unit: "%", paper: 95.6, goal: {op: ">=", target: 98}}
      - {key: detection_rate.unstructured.pf.all, what: "unstructured, particle filter", unit: "%", paper: 80.5, goal: {op: ">=", target: 90}}
      - {key: detection_rate.unstructured.pf-paper.all, what: "unstructured, the paper's particle filter", unit: "%", paper: 80.5}
      - {key: timing_ms.total_pf, what: "segmentation + RANSAC + filter per frame (this run's cores; benchmarks/crop_lines_ms.py is the one-core figure)", unit: ms, paper: 243, goal: {op: "<=", target: 10}}
  crbd:
    paper: halmetschlager
    title: "CRBD: Crop Row Detection Accuracy on real photos"
    command: agrivision experiment crbd --out DIR
    rows:
      - {key: crda_mean, what: "mean CRDA", goal: {op: ">=", target: 0.85}}
      - {key: crda_median, what: "median CRDA"}
  crdld:
    paper: halmetschlager
    title: "CRDLD: the row to follow on real sugar-beet photos"
    command: agrivision experiment crdld --out DIR
    rows:
      - {key: right_row_fraction, what: "share of images where the central row is found"}
      - {key: offset_px_median, what: "median offset error of the found row", unit: px}
      - {key: angle_deg_median, what: "median angle error of the found row", unit: deg}
  cwfid:
    paper: halmetschlager
    title: "CWFID: vegetation segmentation on real red + NIR images"
    command: agrivision experiment cwfid --out DIR
    rows:
      - {key: default.iou_mean, what: "mean IoU of vegetation, SAVI smoothed + Li (default)", goal: {op: ">=", target: 0.85}}
      - {key: ndvi.iou_mean, what: "mean IoU of vegetation, NDVI + Otsu"}
