"""The backend switch (tmskills.data.backends) beyond collection: the heat map's grid of
skills planned in parallel is the grid planned here, skill for skill."""

import sys
import types

import numpy as np
import pytest

from tmskills.data.backends import LocalPool, make_backend
from tmskills.errors import UserError
from tmskills.learn.heatmap import EnergyMap


class PlannedSkills:
    """An 'estimator' whose budget is a fingerprint of each planned skill's reference."""

    def predict_energy(self, skills, batch_size=64):
        return None, np.array([s.position_m.sum() + 10 * s.quat.sum() + s.twist.sum() for s in skills])


def heat_map(backend=None) -> EnergyMap:
    return EnergyMap.build(
        PlannedSkills(), "curved", ("line", "random"), grid=(3, 2), duration_s=1.5, skills_per_point=1, backend=backend
    )


def test_heat_map_planned_by_a_process_pool_is_the_serial_one():
    serial, pooled = heat_map(), heat_map(LocalPool(2))
    for name in ("line", "random"):
        assert np.isfinite(serial.energy_j[name]).all()
        np.testing.assert_array_equal(pooled.energy_j[name], serial.energy_j[name])


def test_unknown_backend_and_misplaced_address_are_user_errors():
    with pytest.raises(UserError, match="unknown backend"):
        make_backend("dask")
    with pytest.raises(UserError, match="--address needs --backend ray"):
        make_backend("local", address="auto")


def test_a_worker_with_other_package_versions_is_refused():
    """A cluster node with another mujoco could write other bytes: the driver stops."""
    from tmskills.data.collect import _check_versions, package_versions
    from tmskills.data.dataset import ShardResult

    mine = package_versions()
    same = dict(mine, python=mine["python"].rsplit(".", 1)[0] + ".99")  # a patch release apart
    _check_versions(ShardResult(0, None, [], {}, 0.0, 0, same), mine)
    with pytest.raises(UserError, match="a worker runs mujoco 0.0"):
        _check_versions(ShardResult(0, None, [], {}, 0.0, 0, dict(mine, mujoco="0.0")), mine)


class FakeRay:
    """What RayBackend asks of Ray, answered as a cluster of 4 CPUs at 10.0.0.7:6379 would."""

    def __init__(self):
        self.joined = None

    def is_initialized(self):
        return self.joined is not None

    def init(self, address=None, **kwargs):
        self.joined = address

    def get_runtime_context(self):
        return types.SimpleNamespace(gcs_address="10.0.0.7:6379")

    def cluster_resources(self):
        return {"CPU": 4.0}

    def nodes(self):
        return [{"Alive": True}]


@pytest.mark.parametrize(
    "address, env, said",
    [
        ("auto", None, "ray: joined the cluster at 10.0.0.7:6379 (--address auto)"),
        (None, "auto", "ray: joined the cluster at 10.0.0.7:6379 (RAY_ADDRESS auto)"),
    ],
)
def test_joining_a_cluster_says_which_one(monkeypatch, address, env, said):
    """``auto`` joins whatever cluster it finds: the log names it, so no run waits in silence."""
    fake = FakeRay()
    monkeypatch.setitem(sys.modules, "ray", fake)
    if env is None:
        monkeypatch.delenv("RAY_ADDRESS", raising=False)
    else:
        monkeypatch.setenv("RAY_ADDRESS", env)
    heard = []
    backend = make_backend("ray", address=address, log=heard.append)
    assert fake.joined == "auto" and heard == [said] and backend.describe() == "ray: 4 CPUs on 1 node"
