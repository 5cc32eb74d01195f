"""The shipped router ACL (config/router_acl.json5), enforced by a Python session in router mode:
an authenticated operator's command arrives; a logged-in viewer's is dropped; no login, no entry."""

import json
import threading
import time
from pathlib import Path

import pytest
import zenoh

from trustnav_bus import BusSettings, Node, RequestError
from trustnav_bus.router import router_config
from trustnav_schemas import keys
from trustnav_schemas.messages import CommandResult, VehicleCommand, VehicleState

CONFIG = Path(__file__).parents[2] / "services/vehicle_gateway/config/router_acl.json5"
USERS = {"operator": "op-pass", "gateway": "gw-pass", "viewer": "view-pass", "planner": "pl-pass"}
COMMAND = keys.VEHICLE_COMMAND.at("uav1")


@pytest.fixture
def acl_router(tmp_path, tcp_port):
    credentials = tmp_path / "credentials.txt"
    credentials.write_text("".join(f"{u}:{p}\n" for u, p in USERS.items()))
    endpoint = f"tcp/127.0.0.1:{tcp_port}"
    config = router_config([endpoint], CONFIG)
    config.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(credentials)))
    with zenoh.open(config):
        yield endpoint, tmp_path


def login(router, user, password, name):
    endpoint, directory = router
    session_config = directory / f"{name}.json5"
    auth = {"transport": {"auth": {"usrpwd": {"user": user, "password": password}}}} if user else {}
    session_config.write_text(json.dumps(auth))
    settings = BusSettings(
        mode="client",
        connect=[endpoint],
        listen=[],
        namespaces=["uav1"],
        instance=name,
        zenoh_config=session_config,
    )
    return Node(name.split("-")[0], settings, handle_signals=False)


def command(command_id):
    return VehicleCommand(stamp_ns=time.time_ns(), command_id=command_id, action="arm", source="t")


def test_only_authenticated_operators_reach_the_command_keys(acl_router):
    arrived: list[int] = []
    got_state = threading.Event()

    def serve(request: VehicleCommand) -> CommandResult:
        return CommandResult(
            stamp_ns=time.time_ns(), command_id=request.command_id, accepted=True, result="OK"
        )

    with login(acl_router, "gateway", USERS["gateway"], "gateway") as gateway:
        gateway.subscribe(COMMAND, lambda c: arrived.append(c.command_id))
        gateway.queryable(COMMAND, serve)
        state_out = gateway.publisher(keys.VEHICLE_STATE.at("uav1"))
        time.sleep(0.5)

        with login(acl_router, "operator", USERS["operator"], "operator") as operator:
            operator.publisher(COMMAND).put(command(1))
            reply = operator.request(COMMAND, command(2), timeout=3.0)
            assert reply.accepted and reply.command_id == 2

        with login(acl_router, "viewer", USERS["viewer"], "viewer") as viewer:
            # The viewer is really on the bus: it receives the gateway's state...
            viewer.subscribe(keys.VEHICLE_STATE.at("uav1"), lambda s: got_state.set())
            time.sleep(0.3)
            state_out.put(VehicleState.example())
            assert got_state.wait(3.0)
            # ...but its command and its query do not get through.
            viewer.publisher(COMMAND).put(command(3))
            with pytest.raises(RequestError):
                viewer.request(COMMAND, command(4), timeout=1.0)
        time.sleep(0.5)
    assert arrived == [1]


@pytest.mark.parametrize(
    ("user", "password"), [(None, None), ("operator", "wrong"), ("mallory", "x")]
)
def test_sessions_without_valid_credentials_are_refused(acl_router, user, password):
    with pytest.raises(Exception, match="Unable to connect"):
        login(acl_router, user, password, "intruder").__enter__()
