"""Property tests of ``--physics`` / ``--selfex FIELD=VALUE``: any text is refused with a message
naming the field or the text, or gives a config holding exactly the value parsed."""

from __future__ import annotations

import argparse
from dataclasses import fields

from hypothesis import given, settings
from hypothesis import strategies as st

from selfex_marl.agents.config import SelfExConfig
from selfex_marl.cli.main import _override
from selfex_marl.config import ConfigError, CreatureConfig

EXAMPLES = 150
values = st.one_of(
    st.text(max_size=8), st.integers(-10**6, 10**6).map(str), st.floats().map(repr),
    st.sampled_from(["true", "FALSE", "none", "nan", "inf", "-inf", "1e400", "0x10", "1_000", " 3 ", ""]),
)


def overrides(config_class):
    names = st.one_of(st.sampled_from([f.name for f in fields(config_class)]), st.text(max_size=6))
    return st.lists(st.tuples(names, values).map(lambda kv: f"{kv[0]}={kv[1]}"), min_size=1, max_size=3)


def check(texts, build, config_class):
    try:
        parsed = [_override(text) for text in texts]
    except argparse.ArgumentTypeError:
        return
    try:
        config = build(parsed)
    except ConfigError as exc:  # a ValueError: the CLI prints it in one line and exits 2
        named = [key for key, _ in parsed] + [repr(key) for key, _ in parsed] + [f.name for f in fields(config_class)]
        assert any(name in str(exc) for name in named)  # the field given, or the one it conflicts with
        return
    assert isinstance(config, config_class)
    for key, value in dict(parsed).items():
        value = "none" if value is None and key == "expected_update" else value  # the field's word, not Python's None
        assert getattr(config, key) == value or (value != value and getattr(config, key) != getattr(config, key))


@settings(max_examples=EXAMPLES, deadline=None)
@given(overrides(CreatureConfig))
def test_physics_overrides_are_refused_by_name_or_applied_exactly(texts):
    check(texts, lambda parsed: CreatureConfig.from_kwargs(**dict(parsed)), CreatureConfig)


@settings(max_examples=EXAMPLES, deadline=None)
@given(overrides(SelfExConfig))
def test_selfex_overrides_are_refused_by_name_or_applied_exactly(texts):
    check(texts, lambda parsed: SelfExConfig.from_dict(dict(parsed)), SelfExConfig)


@settings(max_examples=EXAMPLES, deadline=None)
@given(st.text(max_size=12))
def test_text_without_an_equals_sign_is_an_argument_error(text):
    if "=" in text:
        return
    try:
        _override(text)
    except argparse.ArgumentTypeError as exc:
        assert "expected FIELD=VALUE" in str(exc)
    else:
        raise AssertionError(f"{text!r} was accepted")
