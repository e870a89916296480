"""The episode runtime: the runner, its observers and results, the measures, small I/O helpers.

It stands on :mod:`selfex_marl.envs`, :mod:`selfex_marl.agents` and
:mod:`selfex_marl.messaging`; :mod:`selfex_marl.distributed`, :mod:`selfex_marl.telemetry`,
:mod:`selfex_marl.experiments` and :mod:`selfex_marl.cli` stand on it.
"""
