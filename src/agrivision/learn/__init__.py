"""Learning stage of seed 1 (Sec. III-B): segmentation models, data, training, ONNX, metrics.

* :mod:`~agrivision.learn.models` - ``segnet-resnet50`` (the paper's), ``lraspp-mobilenetv3``
  (fast on a CPU), ``tiny-unet`` (tests, quick runs); trained from scratch (no downloads);
* :mod:`~agrivision.learn.data` - image + mask folders (or Labelme JSON), augmentation;
* :mod:`~agrivision.learn.train` - cross-entropy ignoring class 0, Adadelta, early stopping,
  resumable checkpoints, ``predict``;
* :mod:`~agrivision.learn.onnx` - export and ONNX Runtime inference;
* :mod:`~agrivision.evaluation.segmentation` - confusion matrix, IoU, mIoU, fwIoU (Sec. IV-A.4).
"""
