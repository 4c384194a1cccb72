"""The composition root: the only part of dyngrasp that imports ``envs`` and ``policies``.

It wires scenes, policies and detectors together: the ``dyngrasp`` command (:mod:`.cli`), episodes as jobs
(:mod:`.jobs`), benchmarks and sweeps (:mod:`.bench`), the AP runner (:mod:`.eval_ap`) and the RNGNet data and
training commands (:mod:`.cli_rngnet`).
"""
