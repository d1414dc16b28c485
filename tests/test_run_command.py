import json

from sa_moe.commands.run import run_command
from sa_moe.conf import compose


def test_sa_moe_run_on_the_embedded_default(tmp_path):
    """The README's main job: tiny ELLSA from its config, the shipped tokenizers, espeak speech,
    the tabletop simulator; writes the record, the timeline and the video."""
    cfg = compose(
        [
            "experiment=ellsa",
            "env=tabletop",
            "run.seconds=3",
            "run.progress=false",
            f"run.out_dir={tmp_path}",
            "run.events=[{at: 1.5, text: 'What are you holding?', kind: query}]",
        ]
    )
    out = run_command(cfg)
    rec = out["record"]
    assert len(rec.blocks) == 3
    assert rec.script[1].text == "What are you holding?" and rec.blocks[1].heard
    data = json.loads((tmp_path / "episode.json").read_text())
    assert data["latency"]["realtime_factor_p90"] > 0
    assert (tmp_path / "timeline.png").stat().st_size > 1000
    assert (tmp_path / "front.gif").exists()
    assert rec.env_steps == sum(b.env_steps for b in rec.blocks) > 0
