"""docs/protocol.md holds what the code generates; the schema agrees with the decoders."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from clients import protocol as wire
from clients.protocol import schema

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


def test_the_doc_holds_the_generated_section_as_the_code_generates_it():
    doc = DOC.read_text()
    assert schema.replace_section(doc) == doc, "python -m clients.protocol.schema --write docs/protocol.md"
    section = doc.split(schema.BEGIN, 1)[1].split(schema.END, 1)[0]
    embedded = json.loads(section.split("```json", 1)[1].split("```", 1)[0])
    assert embedded == schema.json_schema()


def test_the_schema_has_every_message_and_says_what_the_decoders_require():
    defs = schema.json_schema()["$defs"]
    assert {m[3] for m in schema.MESSAGES} <= defs.keys()
    assert set(defs["RobotState"]["enum"]) == set(wire.STATES)
    assert set(defs["Kinematics"]["enum"]) == set(wire.KINEMATICS)
    for _, _, cls, name, _, _ in schema.MESSAGES:
        d = defs[name]
        assert d["additionalProperties"] is False, name
        fields = set(cls.__struct_fields__)
        assert set(d["properties"]) == fields, name
        required = set(cls.__struct_fields__[:len(fields) - len(cls.__struct_defaults__)])
        assert set(d.get("required", ())) == required, name
    assert defs["BatchedPoses"]["title"] == "BatchedPoses"
    assert "#/$defs/BatchedPosesJSON" not in json.dumps(defs)


@pytest.mark.parametrize("payload", [m.encode() for m in (
    wire.Pose(1.0, 2.0, 3.0, 0.0, 0.0, 0.0), wire.Goal(1.0, 2.0, radius=0.2, kinematics="diff-drive"),
    wire.Status(1.0, "waiting", waiting_for="r2"))])
def test_what_the_encoders_write_uses_only_the_schema_fields(payload):
    obj = json.loads(payload)
    name = {frozenset(("t", "x", "y", "yaw", "vx", "vy")): "Pose"}.get(frozenset(obj)) or (
        "Goal" if "t" not in obj else "Status")
    d = schema.json_schema()["$defs"][name]
    assert set(d["required"]) <= obj.keys() <= set(d["properties"])


def test_the_check_command_reports_a_stale_doc(tmp_path, capsys):
    stale = tmp_path / "protocol.md"
    stale.write_text(f"intro\n{schema.BEGIN}\nold\n{schema.END}\n")
    assert schema.main(["--check", str(stale)]) == 1 and "out of date" in capsys.readouterr().err
    assert schema.main(["--write", str(stale)]) == 0 and schema.main(["--check", str(stale)]) == 0
    assert stale.read_text().startswith("intro\n") and '"$defs"' in stale.read_text()
    assert schema.main(["--check", str(tmp_path / "missing.md")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_the_module_runs_as_a_command_on_the_real_doc():
    res = subprocess.run([sys.executable, "-m", "clients.protocol.schema", "--check", str(DOC)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
