"""StalkNet (Baweja et al. 2017): stalk count and width from stereo images of a sorghum row.

One module per stage: :mod:`.stereo` (SGBM depth, Sec. 3.1), :mod:`.detector` (Faster R-CNN on
images rotated by 90 deg, Sec. 3.2), :mod:`.snips` (the per-snip FCN, Sec. 3.3, and the
whole-image FCN of its comparison), :mod:`.width` (ellipses, Algorithm 1, Sec. 3.4),
:mod:`.measure` (one stereo frame: ground plane, the band at 12 in, widths, positions),
:mod:`.count` (views merged by position, ranges), :mod:`.runner` (frames in, stalks out: the
runner of ``agrivision stalks measure``), :mod:`.training` (training sets from simulated
episodes), :mod:`.checkpoint` (task-tagged checkpoints) and :mod:`.preview` (overlays).
"""
