"""Training runs: the four experiments' presets (:mod:`~armrl.train.presets`), the one
reference loop (:mod:`~armrl.train.loop`) and its compiled twin
(:mod:`~armrl.train.fused`), the trainer and evaluation (:mod:`~armrl.train.trainer`),
run directories and checkpoints (:mod:`~armrl.train.runs`,
:mod:`~armrl.train.checkpoint`) and the session of ``armrl train``
(:mod:`~armrl.train.session`)."""
