"""Matsuzaki et al. 2018: 3-D semantic maps of greenhouses, refined by where the robot drove,
and the cost maps a robot plans on.

* :mod:`.voxels`: label histograms in 0.2 m voxels (eq. 1), incremental (a hash of voxel keys);
* :mod:`.traversal`: the voxels inside the robot's cuboid along its drive and their Bayes
  refinement (eq. 2, Table I);
* :mod:`.odometry`, :mod:`.slam`: RGB-D feature odometry, keyframes, loop closures and Open3D's
  pose graph (RTAB-Map's role in the paper);
* :mod:`.runner`: :class:`~agrivision.mapping.runner.MapRunner`, a recording to a refined map
  (``agrivision map``);
* :mod:`.costmap`, :mod:`.planning`: the traversability cost map and minimum-cost paths;
* :mod:`.export`: the map and labelled clouds as PLY.

The greenhouse simulator is :mod:`agrivision.sim.greenhouse` / :mod:`agrivision.sim.greenhouse_drive`.
"""
