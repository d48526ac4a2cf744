"""What a deployment's car is (``s2s deploy --sim``, recorded as the artifact's ``backend``): the high-fidelity
PyBullet car, or a dynamics model stepping it as the learned env does (:mod:`s2s.core.transfer.learned_car`)."""

PYBULLET, LEARNED = "pybullet", "learned"
SIMULATORS = (PYBULLET, LEARNED)
