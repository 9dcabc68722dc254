"""Previews people look at: captions and contact sheets (:mod:`~phygile.viz.sheet`), tracking rollouts drawn with
their reference as a ghost (:mod:`~phygile.viz.rollout`) and the ``previews`` stage (:mod:`~phygile.viz.previews`).
The 3D scene itself is :mod:`phygile.robot.render`."""
