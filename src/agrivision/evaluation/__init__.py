"""Evaluation measures shared by every pipeline, each scored against exact ground truth.

* :mod:`.segmentation`: confusion matrix, per-class IoU, mean IoU, frequency-weighted IoU
  (Bakken et al. 2021 Sec. IV-A.4; also the greenhouse and stalk masks);
* :mod:`.crda`: Crop Row Detection Accuracy of the Crop Row Benchmark (Vidović et al. 2016);
* :mod:`.detection`: crop-line detection rates within tolerances (Halmetschlager et al. Table 1).
"""
