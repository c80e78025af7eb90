"""Fixtures shared by every test: loopback zenoh, unique prefixes, leak checks.

Integration tests run real zenoh sessions on 127.0.0.1 with multicast scouting off
and a unique key prefix per test (DESIGN §9). A test that leaves a zenoh callback
thread alive (an unclosed session) fails here, not as a hang at exit.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import AsyncIterator, Iterator

import pytest

from common.bus import Bus
from common.config import StationConfig, ZenohSettings, load
from tests.support import DATA, REPO, free_port, python_env, spawn

__all__ = ["DATA", "REPO", "free_port", "python_env", "spawn"]


#: the suite's longest tests, each at the head of one worker's share (`make test` runs two
#: workers with --dist worksteal, which splits the list in halves and lets an idle worker take
#: the other's remaining tests): one that starts last is the run's tail (the rig alone takes
#: ~70 s). The order of the others is unchanged.
LONG_FIRST = ("tests/integration/test_rig.py", "tests/browser/test_session.py")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    def which(item: pytest.Item) -> int:
        path = str(item.fspath).replace("\\", "/")
        return next((i for i, p in enumerate(LONG_FIRST) if path.endswith(p)), -1)

    heads = [[it for it in items if which(it) == i] for i in range(len(LONG_FIRST))]
    rest = [it for it in items if which(it) < 0]
    half = max(0, len(items) // 2 - len(heads[0]))
    items[:] = [*heads[0], *rest[:half], *heads[1], *rest[half:]]


@pytest.fixture
def endpoint() -> str:
    """A free loopback TCP endpoint for this test's router."""
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def prefix(request: pytest.FixtureRequest) -> str:
    """A key prefix no other test uses."""
    name = "".join(c if c.isalnum() else "-" for c in request.node.name)[:40].strip("-")
    return f"t-{name}-{uuid.uuid4().hex[:8]}"


@pytest.fixture
async def router(endpoint: str) -> AsyncIterator[Bus]:
    """A zenoh router (a Python session in router mode) listening on ``endpoint``."""
    bus = await Bus.open(ZenohSettings(mode="router", listen=(endpoint,)))
    yield bus
    await bus.close()


@pytest.fixture
def station(prefix: str, endpoint: str) -> StationConfig:
    """A station config that joins this test's router as a peer, with its own prefix."""
    return load(
        None,
        [f'prefix="{prefix}"', f'zenoh.connect=["{endpoint}"]', "up.stats_interval_s=1.0"],
    )


@pytest.fixture
async def bus(router: Bus, station: StationConfig) -> AsyncIterator[Bus]:
    """A peer session connected to the router."""
    b = await Bus.open(station.zenoh)
    yield b
    await b.close()


@pytest.fixture
async def bus2(router: Bus, station: StationConfig) -> AsyncIterator[Bus]:
    """A second peer session connected to the router."""
    b = await Bus.open(station.zenoh)
    yield b
    await b.close()


@pytest.fixture(autouse=True)
def no_zenoh_threads_left() -> Iterator[None]:
    """Fail a test that leaves a zenoh callback thread (an unclosed session) behind."""
    yield
    deadline = time.monotonic() + 3.0
    while True:
        left = [
            t.name
            for t in threading.enumerate()
            if ("pyo3" in t.name or t.name.startswith("mimics-pump")) and t.is_alive()
        ]
        if not left or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    assert not left, f"zenoh callback threads still alive (unclosed session?): {left}"
