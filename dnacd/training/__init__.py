"""Batch training of the inner layers, off the fast path.

- jobs.py: TrainConfig, TrainJob, TrainResult, the batch plan and the loss (pure data).
- core_numpy.py, core_torch.py: one training cycle each (numpy is the default,
  torch the reference); backends.py picks one by name.
- worker.py: the worker process (its main, SIGINT ignored, scheduler policy, test faults).
- supervisor.py: the runners (inline, thread, process) and the restart of a dead or hung worker.
- apply.py: the apply rule (new weights at the first step >= apply_delay after the buffer filled, once trained).
- learner.py: InnerLayerTraining, the learner a controller is given (dnacd.control.learner's contract).
- build.py: make_learner, and build_controller (a controller wired with it).
"""
