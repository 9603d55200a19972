"""Reading the documentation's pages: their code blocks and the shell commands in them (the docs
test checks every command; tests/ros/test_doc_recipes.py runs the nodes' recipes)."""

from __future__ import annotations

import shlex
from dataclasses import dataclass
from pathlib import Path

from support import REPO

README = REPO / "README.md"
PAGES = [README, *sorted((REPO / "docs").glob("*.md"))]
SHELL = {"sh", "bash", "console"}


@dataclass(frozen=True)
class Block:
    page: Path
    line: int           # of the opening fence, 1-based
    language: str
    lines: tuple[str, ...]


def blocks(page: Path) -> list[Block]:
    out, current, start, language = [], None, 0, ""
    for number, line in enumerate(page.read_text().splitlines(), 1):
        if line.startswith("```"):
            if current is None:
                current, start, language = [], number, line[3:].strip()
            else:
                out.append(Block(page, start, language, tuple(current)))
                current = None
        elif current is not None:
            current.append(line)
    assert current is None, f"{page.name}:{start}: code block never closed"
    return out


def prose(page: Path) -> list[tuple[int, str]]:
    """The page's lines outside code blocks, numbered."""
    inside, out = False, []
    for number, line in enumerate(page.read_text().splitlines(), 1):
        if line.startswith("```"):
            inside = not inside
        elif not inside:
            out.append((number, line))
    return out


def shell_commands(block: Block) -> list[list[str]]:
    """The commands of a shell block, each as its words."""
    lines, joined = [], ""
    for line in block.lines:
        if block.language == "console":
            if not line.startswith("$ "):
                continue
            line = line[2:]
        if line.endswith("\\"):
            joined += line[:-1] + " "
            continue
        lines.append(joined + line)
        joined = ""
    commands = []
    for line in lines:
        words = shlex.split(line, comments=True)
        while words and words[-1] == "&":
            words.pop()
        command: list[str] = []
        for word in words + ["&&"]:
            if word == "&&":
                if command:
                    commands.append(command)
                command = []
            else:
                command.append(word)
    return commands
