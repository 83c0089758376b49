"""Robot-supervised crop-row segmentation and row following (Bakken, Ponnambalam, Moore, Gjevestad
and From, "Robot-supervised Learning of Crop Row Segmentation", ICRA 2021).

Stages, in the order a drive goes through them:

1. :mod:`.fieldmodel` - the virtual field model (Sec. III-A: crop rows and lanes as rectangles)
   placed on the local row of a surveyed row map;
2. :mod:`.labels` - the model projected into the camera image: automatic labels;
3. :mod:`.labelling` - :class:`~.labelling.LabelRunner`, labels for every GNSS-posed frame of a
   recording (``agrivision label``);
4. the segmentation CNN trained on those labels lives in :mod:`agrivision.learn` (Sec. III-B);
5. :mod:`.guidance` - heading deviation and lateral offset from a class mask (Sec. III-C), a
   row Kalman filter; :mod:`.guiding` - :class:`~.guiding.GuidanceRunner` (``agrivision guide``);
6. :mod:`.control` - a Stanley steering law for the closed loop (ours).

GNSS poses come from the frame source (:mod:`agrivision.sources`), shared with every pipeline.
"""
