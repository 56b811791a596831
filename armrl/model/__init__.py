"""The arm and its world: a URDF loaded by Pinocchio (:mod:`~armrl.model.arm`), the
scene's obstacles and destination (:mod:`~armrl.model.scene`), coal's collision checks
(:mod:`~armrl.model.collision`) and the generator of planar-arm URDFs
(:mod:`~armrl.model.urdfgen`).  Nothing here steps time: that is :mod:`armrl.sim`."""
