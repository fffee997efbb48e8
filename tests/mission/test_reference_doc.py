"""missions/README.md is the mission writers' reference: it names every key the schema accepts."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel

from groundstation.mission import schema

README = (Path(__file__).parents[2] / "missions" / "README.md").read_text(encoding="utf-8")


def test_readme_documents_every_key_of_every_model() -> None:
    models = [m for m in vars(schema).values() if isinstance(m, type) and issubclass(m, BaseModel)
              and m.__module__ == schema.__name__]
    keys = {(m.__name__, k) for m in models for k, f in m.model_fields.items() if not f.exclude}
    missing = sorted(f"{model}.{key}" for model, key in keys if f"| `{key}` |" not in README)
    assert missing == []
    assert all(f"`{kind}`" in README or f"- {kind}" in README for kind in schema.STEP_MODELS)
