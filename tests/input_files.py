"""A valid file of each type auvtune reads, for the bad-input catalogue and the fuzz tests."""

from __future__ import annotations

from auvtune.files import packaged_text


def valid_files(log: bytes) -> dict[str, bytes]:
    """File name -> bytes of a valid file of each type; ``log`` is the log file's bytes."""
    t200 = packaged_text("scenarios/t200.toml")
    return {
        "vehicle.toml": packaged_text("bluerov_paper.toml").encode(),
        "study.toml": packaged_text("studies/heading.toml").encode(),
        "scenarios.toml": packaged_text("scenarios/realistic.toml").encode(),
        "thrusters.toml": t200.encode(),
        "curved.toml": t200.replace('curve = "t200_16v"', 'curve = "curve.csv"').encode(),
        "curve.csv": packaged_text("t200/t200_16v.csv").encode(),
        "tloss.toml": b'[[disturbances]]\nname = "table"\n'
        b't_loss = [{ axis = "u", kind = "file", file = "tloss.csv" }]\n',
        "tloss.csv": b"t,u\n0,0\n10,-0.1\n30,-0.1\n",
        "log.csv": log,
        "waypoints.toml": b"times = [6, 12, 18]\nvalues = [1.5, 1.0, 0]\nduration = 30\n",
        "reference.csv": b"t,value\n0,0\n1,1\n2,0.5\n3,0.5\n",
        "models.toml": packaged_text("sysid_models.toml").encode(),
        "settings.toml": packaged_text("reproduce.toml").encode(),
    }
