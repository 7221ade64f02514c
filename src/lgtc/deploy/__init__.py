"""From a checkpoint to robots (docs/deploy.md): ONNX export of one agent's tick and of the team
tick (``export``), a decentralized multi-process runtime over Eclipse Zenoh (``runtime``), the
robot interface (``robot``; a Crazyflie back end in ``crazyflie``) and quadrotor dynamics
(``quadrotor``).

This room sits above ``eval`` (it loads checkpoints and reuses the rollout metrics); only the
CLI imports it. Optional dependencies (onnx, onnxruntime, eclipse-zenoh, mujoco) are the
``deploy`` extra (cflib: ``crazyflie``) and are imported where they are used.
"""
