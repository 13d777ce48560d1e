"""LazyInfos (envs/lazy_infos.py): a dict whose values are built when a key is first read, and
which every reader sees as the plain dict of the same keys and values, in the same order."""

import copy
import json
import pickle

import numpy as np

from tmskills.envs.lazy_infos import LazyInfos

BUILT: list = []


def _value(snapshot, key):
    BUILT.append(key)
    return snapshot[key]


def _lazy():
    BUILT.clear()
    plain = {"a": 1.0, "_a": True, "b": [2], "_b": False}
    return LazyInfos(dict.fromkeys(plain, _value), plain), plain


def test_a_key_is_built_only_when_it_is_read():
    infos, plain = _lazy()
    assert isinstance(infos, dict) and len(infos) == 4 and "b" in infos and "z" not in infos
    assert BUILT == []
    assert infos["b"] == [2] and infos.get("a") == 1.0 and infos.get("z", 7) == 7
    assert BUILT == ["b", "a"]
    infos["b"]  # built once
    assert BUILT == ["b", "a"]


def test_every_whole_dict_read_sees_the_plain_dict_in_its_order():
    for read in (
        list,
        lambda d: list(d.keys()),
        lambda d: list(d.items()),
        lambda d: list(d.values()),
        lambda d: list({**d}.items()),
        lambda d: list(dict(d).items()),
        lambda d: list(copy.copy(d).items()),
        lambda d: list(copy.deepcopy(d).items()),
        lambda d: list(pickle.loads(pickle.dumps(d)).items()),
        lambda d: json.dumps(d),
        repr,
    ):
        infos, plain = _lazy()
        infos["b"]  # one key built before the rest: the order is still the plain dict's
        assert read(infos) == read(plain), read
    infos, plain = _lazy()
    assert (infos == plain) is True and (infos != plain) is False
    assert type(copy.deepcopy(infos)) is dict and type(pickle.loads(pickle.dumps(infos))) is dict


def test_writes_work_as_on_a_dict():
    infos, plain = _lazy()
    infos["episode"] = {"r": np.zeros(2)}  # a wrapper's key, after the step's
    infos["a"] = 5.0  # set before it was built: never built
    del infos["_b"]
    assert infos.pop("b") == [2] and infos.pop("zz", None) is None
    assert infos.setdefault("_a") is True
    assert list(infos) == ["a", "_a", "episode"] and infos["a"] == 5.0
    assert "a" not in BUILT
    infos.update(c=3)
    infos |= {"d": 4}
    assert list(infos.items())[-2:] == [("c", 3), ("d", 4)]
    infos.clear()
    assert len(infos) == 0 and dict(infos) == {}
