"""What is built on trained runs and on the simulator: the report and reproduction of
Table 2 and Figures 2-4 (:mod:`~armrl.tools.report`, :mod:`~armrl.tools.reproduce`), the
physics cross-check against PyBullet and MuJoCo (:mod:`~armrl.tools.crosscheck`), the
speed bench (:mod:`~armrl.tools.bench`) and hyperparameter sweeps
(:mod:`~armrl.tools.sweep`)."""
