"""The learners on CMACs, batched over independent lanes.

- :mod:`~armrl.learn.tiles`: the tile coder (Albus's CMAC);
- :mod:`~armrl.learn.streams`: per-lane random streams;
- :mod:`~armrl.learn.traces`: the eligibility queue of section 3;
- :mod:`~armrl.learn.base`: what both learners share;
- :mod:`~armrl.learn.ahc`: AHC with Williams' Gaussian actor, Eq. 1-4;
- :mod:`~armrl.learn.qlearning`: Q-learning with Boltzmann exploration, Eq. 5-6;
- :mod:`~armrl.learn.agents`: choosing one from its config.
"""
