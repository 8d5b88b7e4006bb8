"""``fpcontrol completion``: print the shell code that tab-completes fpcontrol (argcomplete).

Commands, options, shipped design names (``fpcontrol init``) and file names complete. Load
it once per shell, or add the line to the shell's start-up file::

    eval "$(fpcontrol completion bash)"            # ~/.bashrc
    eval "$(fpcontrol completion zsh)"             # ~/.zshrc (after compinit)
    fpcontrol completion fish | source             # ~/.config/fish/config.fish
"""

from __future__ import annotations

NAME = "completion"
HELP = ("Print the shell code for tab completion of fpcontrol, e.g. "
        "eval \"$(fpcontrol completion bash)\" in ~/.bashrc.")

SHELLS = ("bash", "zsh", "fish", "powershell")


def add_arguments(p):
    p.add_argument("shell", choices=SHELLS, metavar="SHELL",
                   help=f"the shell to print the code for: {', '.join(SHELLS)}")


def run(args) -> int:
    import argcomplete

    print(argcomplete.shellcode(["fpcontrol"], shell=args.shell), end="")
    return 0
