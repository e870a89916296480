"""One process per lymphnode: the tcp transport, the agent process and the environment server.

See ``docs/distributed.md`` for the process layout, the wire format, the fault model and
the timeouts.
"""

from selfex_marl.distributed.faults import FAULT_KINDS, Fault, check_faults, parse_fault

__all__ = ["FAULT_KINDS", "Fault", "check_faults", "parse_fault"]
