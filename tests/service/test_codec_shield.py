"""The ``shield`` block of ``riskgame.plan/1``: an optional, compatible extension."""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import pytest
from riskgame.models.scene import ShieldReport
from riskgame.service.codec import MessageError, decode_plan, encode_plan
from service_samples import make_plan

REPORT = ShieldReport(intervened=True, rule="lane_change_abort", against="h3", min_margin_m=-0.1 + 0.2 * 1e-3,
                      decel=5.5, unresolved=False, first_danger_s=0.30000000000000004)


def _obj(plan) -> dict:
    return json.loads(encode_plan(plan))


def test_a_plan_with_a_shield_report_round_trips_exactly():
    plan = replace(make_plan(), shield=REPORT)
    assert decode_plan(encode_plan(plan)) == plan
    quiet = replace(make_plan(), shield=ShieldReport(intervened=False, min_margin_m=None))
    assert decode_plan(encode_plan(quiet)) == quiet


def test_old_plans_without_the_field_decode_as_unchecked():
    obj = _obj(make_plan())
    assert "shield" not in obj  # a plan without a report is encoded as before
    assert decode_plan(encode_plan(make_plan())).shield is None
    obj["shield"] = None
    assert decode_plan(json.dumps(obj).encode()).shield is None


def test_the_contract_example_decodes_with_its_shield():
    text = (Path(__file__).resolve().parents[2] / "docs" / "contracts" / "messages.md").read_text()
    block = re.search(r"```json\n(\{\"schema\": \"riskgame.plan/1\".*?)\n```", text, re.DOTALL).group(1)
    obj = json.loads(block)
    obj.pop("horizon")  # the example abbreviates its trajectory to one point
    plan = decode_plan(json.dumps(obj).encode())
    assert plan.shield == ShieldReport(True, "longitudinal", "h3", -1.2, 5.5, False, 0.4)


def test_missing_shield_fields_take_defaults_and_unknown_ones_are_ignored():
    obj = _obj(make_plan())
    obj["shield"] = {"intervened": True, "future_field": [1, 2]}
    assert decode_plan(json.dumps(obj).encode()).shield == ShieldReport(intervened=True)


@pytest.mark.parametrize("shield, reason", [
    ("yes", "bad_type"),
    ({"intervened": "yes"}, "bad_type"),
    ({"decel": -1.0}, "bad_value"),
    ({"rule": ""}, "bad_value"),
    ({"rule": 3}, "bad_type"),
    ({"min_margin_m": "far"}, "bad_type"),
    ({"against": 7}, "bad_type"),
])
def test_bad_shield_blocks_are_rejected_with_a_reason(shield, reason):
    obj = _obj(make_plan())
    obj["shield"] = shield
    with pytest.raises(MessageError) as err:
        decode_plan(json.dumps(obj).encode())
    assert err.value.reason == reason and "shield" in str(err.value)


def test_the_encoder_refuses_a_report_a_decoder_would_drop():
    with pytest.raises(MessageError, match="shield"):
        encode_plan(replace(make_plan(), shield=replace(REPORT, decel=-2.0)))
