"""Versioned prompt files: ``## system`` / ``## user`` sections with ``{placeholders}``."""

from __future__ import annotations

import hashlib
from importlib import resources


def load_prompt(name: str) -> tuple[str, str, str]:
    """(system, user_template, sha256) of ``<name>.md``."""
    text = (resources.files(__package__) / f"{name}.md").read_text(encoding="utf-8")
    if "## system" not in text or "## user" not in text:
        raise ValueError(f"prompt {name}.md needs '## system' and '## user' sections")
    system = text.split("## system", 1)[1].split("## user", 1)[0].strip()
    user = text.split("## user", 1)[1].strip()
    return system, user, hashlib.sha256(text.encode()).hexdigest()
