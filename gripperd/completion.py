"""Bash completion generated from an argparse tree (`gripperd completion bash`,
`gripperctl completion bash`).

The script knows every subcommand (nested ones too), every option of each, the options that
take a value (their choices are offered, file names where the value is a file) and the choices
of positional arguments.  Install it with
``gripperctl completion bash > ~/.local/share/bash-completion/completions/gripperctl`` (and the
same for gripperd), or ``source <(gripperctl completion bash)`` in ``~/.bashrc``.
"""

from __future__ import annotations

import argparse
import re
import shlex
from dataclasses import dataclass, field

FILE_HINT = re.compile(r"FILE|DIR|PATH|\.h5|\.toml|\.png|\.csv|\.nc|\.json|LINK", re.I)
SHELLS = ("bash",)


@dataclass
class Node:
    """One parser of the tree: its subcommands, options and what their values may be."""

    subcommands: list[str] = field(default_factory=list)
    options: list[str] = field(default_factory=list)
    value_options: dict[str, str] = field(default_factory=dict)  # option -> words or "@file"
    positional: str = ""  # words, or "@file"


def _values(action: argparse.Action) -> str:
    if action.choices is not None:
        return " ".join(str(c) for c in action.choices)
    metavar = action.metavar if isinstance(action.metavar, str) else " ".join(action.metavar or ())
    hint = f"{metavar or ''} {action.dest}"
    return "@file" if FILE_HINT.search(hint) or action.type is not None and getattr(
        action.type, "__name__", "") == "Path" else ""


def walk(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()
         ) -> dict[tuple[str, ...], Node]:
    """Every parser of the tree by its subcommand path."""
    nodes: dict[tuple[str, ...], Node] = {}
    node = nodes.setdefault(path, Node())
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            hidden = {a.dest for a in action._choices_actions if a.help == argparse.SUPPRESS}
            for name, sub in action.choices.items():
                if name not in hidden:
                    node.subcommands.append(name)
                    nodes.update(walk(sub, (*path, name)))
        elif action.option_strings:
            if action.help == argparse.SUPPRESS:
                continue
            node.options.extend(action.option_strings)
            if action.nargs != 0:
                for opt in action.option_strings:
                    node.value_options[opt] = _values(action)
        elif not node.positional:
            node.positional = _values(action)
    return nodes


def _func(prog: str) -> str:
    return "_" + re.sub(r"\W", "_", prog) + "_complete"


def bash(parser: argparse.ArgumentParser, prog: str) -> str:
    """A bash completion script for ``prog`` from its parser."""
    nodes = walk(parser)
    fn = _func(prog)

    def q(words: list[str] | str) -> str:
        return shlex.quote(words if isinstance(words, str) else " ".join(words))

    subs = "\n".join(f"        {q(' '.join(p))}) echo {q(n.subcommands)} ;;"
                     for p, n in nodes.items() if n.subcommands)
    opts = "\n".join(f"        {q(' '.join(p))}) echo {q(n.options)} ;;"
                     for p, n in nodes.items() if n.options)
    takes = "\n".join(f"        {q(' '.join(p))}) echo {q(list(n.value_options))} ;;"
                      for p, n in nodes.items() if n.value_options)
    values = "\n".join(f"        {q(' '.join(p) + '|' + o)}) echo {q(v)} ;;"
                       for p, n in nodes.items() for o, v in n.value_options.items() if v)
    positional = "\n".join(f"        {q(' '.join(p))}) echo {q(n.positional)} ;;"
                           for p, n in nodes.items() if n.positional and not n.subcommands)
    return f"""# bash completion for {prog}, generated from its parser ({prog} completion bash)
{fn}_table() {{  # $1: what, $2: the subcommand path
    case "$1" in
    subs) case "$2" in
{subs}
        esac ;;
    opts) case "$2" in
{opts}
        esac ;;
    takes) case "$2" in
{takes}
        esac ;;
    values) case "$2" in
{values}
        esac ;;
    positional) case "$2" in
{positional}
        esac ;;
    esac
}}

{fn}() {{
    local cur="${{COMP_WORDS[COMP_CWORD]}}" prev="" node="" w i skip=0
    for ((i = 1; i < COMP_CWORD; i++)); do
        w="${{COMP_WORDS[i]}}"
        if ((skip)); then skip=0; continue; fi
        if [[ "$w" == -* ]]; then
            [[ " $({fn}_table takes "$node") " == *" $w "* ]] && skip=1
            continue
        fi
        [[ " $({fn}_table subs "$node") " == *" $w "* ]] && node="${{node:+$node }}$w"
    done
    ((COMP_CWORD > 1)) && prev="${{COMP_WORDS[COMP_CWORD-1]}}"
    local words
    COMPREPLY=()
    if [[ -n "$prev" && "$prev" == -* ]] && \\
            [[ " $({fn}_table takes "$node") " == *" $prev "* ]]; then
        words="$({fn}_table values "$node|$prev")"
        if [[ "$words" == @file ]]; then
            mapfile -t COMPREPLY < <(compgen -f -- "$cur")
        elif [[ -n "$words" ]]; then
            mapfile -t COMPREPLY < <(compgen -W "$words" -- "$cur")
        fi
        return 0
    fi
    if [[ "$cur" == -* ]]; then
        mapfile -t COMPREPLY < <(compgen -W "$({fn}_table opts "$node")" -- "$cur")
        return 0
    fi
    words="$({fn}_table subs "$node")"
    local pos="$({fn}_table positional "$node")"
    if [[ "$pos" == @file ]]; then
        mapfile -t COMPREPLY < <(compgen -f -- "$cur")
    elif [[ -n "$words$pos" ]]; then
        mapfile -t COMPREPLY < <(compgen -W "$words $pos" -- "$cur")
    fi
    return 0
}}
complete -o filenames -F {fn} {prog}
"""


def script(shell: str, parser: argparse.ArgumentParser, prog: str) -> str:
    if shell != "bash":
        raise ValueError(f"no completion for {shell!r}: only {', '.join(SHELLS)}")
    return bash(parser, prog)
