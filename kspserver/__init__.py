"""KSP without KSP: a kRPC server over the simulator (`agent serve`).

KSPDG's own environment classes, its runner and any agent written for the challenge talk to Kerbal
Space Program through kRPC. This package answers them as the game would, from `sim`'s physics, so
KSPDG's real code path runs headless on any machine. It imports `sim` and `krpc`; nothing imports
it but the `agent serve` command (through the entry point in pyproject.toml).

    from kspserver import KRPCServer
    with KRPCServer(rpc_port=0, stream_port=0) as server:   # free ports; kRPC's are 50000/50001
        print(server.rpc_address)

docs/kspdg-server.md says what is emulated and how faithfully.
"""
from kspserver.server import KRPCServer

__all__ = ["KRPCServer"]
