#!/usr/bin/env python3
"""MAVSDK-Python (gRPC API) example style: list all parameters, change two."""

import asyncio
import os
import sys

from mavsdk_grpc import System


async def run():
    drone = System(port=int(os.environ.get("MAVSDK_SERVER_PORT", "50051")))
    await drone.connect(system_address=sys.argv[1] if len(sys.argv) > 1
                        else "udpin://0.0.0.0:14540")

    print("Waiting for drone to connect...")
    async for state in drone.core.connection_state():
        if state.is_connected:
            print("-- Connected to drone!")
            break

    all_params = await drone.param.get_all_params()
    for param in all_params.int_params:
        print(f"{param.name}: {param.value}")
    for param in all_params.float_params:
        print(f"{param.name}: {param.value}")
    print(f"-- {len(all_params.int_params) + len(all_params.float_params)} parameters")

    await drone.param.set_param_float("MPC_XY_CRUISE", 3.5)
    await drone.param.set_param_int("COM_OBL_RC_ACT", 4)
    print("MPC_XY_CRUISE:", await drone.param.get_param_float("MPC_XY_CRUISE"))
    print("COM_OBL_RC_ACT:", await drone.param.get_param_int("COM_OBL_RC_ACT"))


if __name__ == "__main__":
    asyncio.run(run())
