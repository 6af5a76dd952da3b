#!/usr/bin/env python3
"""Man-page parts and shell completion from the real programs and docs (run by the build).

    manpages.py commands BIN/magrigctl OUT.h2m      magrigctl's subcommands with their options,
                                                    from each `--help`, for help2man --include
    manpages.py completion BIN/magrigctl OUT        bash completion: subcommands, options, the
                                                    values an option lists ("a | b | c")
    manpages.py config docs/configuration.md OUT.5  magrigd.json(5) from the key table

Nothing here is written by hand twice: a new option or key appears in the pages and the
completion at the next build.
"""
import re
import subprocess
import sys

# "  -o,--output TEXT=default   help": names, a value's type (one space after the names, in
# capitals), its default, the help.
OPTION = re.compile(r"^  (-[\w-]+(?:,-[\w-]+)*)(?: ([A-Z][A-Z_:\[\]]*))?(?:=\S*)?(?: \.\.\.)?\s*(.*)$")


def help_of(binary, *args):
    out = subprocess.run([binary, *args, "--help"], capture_output=True, text=True, check=True)
    return out.stdout


def sections(text):
    """{section title: [lines]} of a CLI11 help text."""
    found, current = {}, None
    for line in text.splitlines():
        m = re.match(r"^(\w[\w ]*):$", line)
        if m:
            current = m.group(1)
            found[current] = []
        elif current is not None and line.strip():
            found[current].append(line)
    return found


def options(text):
    """[(names, takes_value, choices, help)] of one help text's Options."""
    out = []
    lines = sections(text).get("Options", [])
    for i, line in enumerate(lines):
        m = OPTION.match(line)
        if not m:
            continue
        names = [n.strip() for n in m.group(1).split(",")]
        help_text = m.group(3).strip()
        if not help_text and i + 1 < len(lines) and not lines[i + 1].lstrip().startswith("-"):
            help_text = lines[i + 1].strip()  # CLI11 wraps a long option line
        takes = m.group(2) is not None
        choices = []
        c = re.match(r"^([\w.-]+(?:\s*\|\s*[\w.-]+)+)", help_text)
        if takes and c:
            choices = [x.strip() for x in c.group(1).split("|")]
        out.append((names, takes, choices, help_text))
    return out


def subcommands(binary):
    lines = sections(help_of(binary)).get("Subcommands", [])
    return [(l.split()[0], " ".join(l.split()[1:])) for l in lines if l.startswith("  ")]


def roff(text):
    text = text.replace("\\", "\\e").replace("-", "\\-")
    text = re.sub(r"`([^`]*)`", r"\\fB\1\\fR", text)
    # Non-ASCII as roff's Unicode escapes: every formatter reads them, with or without preconv.
    return "".join(c if ord(c) < 128 else "\\[u%04X]" % ord(c) for c in text)


def commands(binary, out):
    with open(out, "w") as f:
        f.write("[COMMANDS]\n")
        for name, summary in subcommands(binary):
            text = help_of(binary, name)
            usage = next((l for l in text.splitlines() if l.startswith("Usage:")), "")
            usage = usage.replace("Usage: ", "").replace(binary, "magrigctl")
            f.write(f".SS {roff(name)}\n{roff(summary)}\n.br\n\\fB{roff(usage)}\\fR\n")
            for names, takes, _, help_text in options(text):
                if "--help" in names:
                    continue
                f.write(f".TP\n\\fB{roff(', '.join(names))}\\fR\n{roff(help_text)}\n")
        f.write("[SEE ALSO]\nmagrigd(8), magrigd.json(5). The API: docs/api.md in the source.\n")


def completion(binary, out):
    globals_ = options(help_of(binary))
    subs = subcommands(binary)
    lines = [
        "# bash completion for magrigctl, made from its --help by scripts/manpages.py",
        "_magrigctl() {",
        "  local cur prev sub i",
        "  cur=${COMP_WORDS[COMP_CWORD]}",
        "  prev=${COMP_WORDS[COMP_CWORD-1]}",
        "  sub=",
        "  for ((i = 1; i < COMP_CWORD; i++)); do",
        "    case ${COMP_WORDS[i]} in",
        "      " + "|".join(n for n, _ in subs) + ") sub=${COMP_WORDS[i]}; break ;;",
        "    esac",
        "  done",
        "  local opts values",
    ]

    def value_cases(opts, indent):
        cases = []
        for names, takes, choices, _ in opts:
            if not takes:
                continue
            words = " ".join(choices)
            action = (f'COMPREPLY=($(compgen -W "{words}" -- "$cur")); return'
                      if choices else 'COMPREPLY=($(compgen -f -- "$cur")); return')
            cases.append(f"{indent}{'|'.join(names)}) {action} ;;")
        return cases

    def unique(opts):
        seen, out = set(), []
        for o in opts:
            if tuple(o[0]) not in seen:
                seen.add(tuple(o[0]))
                out.append(o)
        return out

    lines.append('  case $sub in')
    lines.append('    "")')
    lines.append("      case $prev in")
    lines += value_cases(globals_, "        ")
    lines.append("      esac")
    all_global = " ".join(n for names, _, _, _ in globals_ for n in names)
    lines.append(f'      opts="{all_global} {" ".join(n for n, _ in subs)}" ;;')
    for name, _ in subs:
        opts = unique(options(help_of(binary, name)) + globals_)
        lines.append(f"    {name})")
        lines.append("      case $prev in")
        lines += value_cases(opts, "        ")
        lines.append("      esac")
        lines.append(f'      opts="{" ".join(n for names, _, _, _ in opts for n in names)}" ;;')
    lines.append("  esac")
    lines.append('  if [[ $cur == -* || -z $sub ]]; then')
    lines.append('    COMPREPLY=($(compgen -W "$opts" -- "$cur"))')
    lines.append("  else")
    lines.append('    COMPREPLY=($(compgen -f -- "$cur"))')
    lines.append("  fi")
    lines.append("}")
    lines.append("complete -F _magrigctl magrigctl")
    with open(out, "w") as f:
        f.write("\n".join(lines) + "\n")


def config(markdown, out):
    text = open(markdown, encoding="utf-8").read()
    intro = text.split("\n| key |")[0].split("\n", 1)[1].strip()
    rows = re.findall(r"^\| `([^|]+)` \| ([^|]*) \| (.*) \|$", text, re.M)
    with open(out, "w") as f:
        f.write('.TH MAGRIGD.JSON 5 "" "magrig" "File formats"\n.SH NAME\n'
                "magrigd.json \\- configuration of magrigd, the magnetometer calibration rig "
                "daemon\n.SH SYNOPSIS\n/etc/magrigd/magrigd.json\n.SH DESCRIPTION\n")
        for para in intro.split("\n\n"):
            f.write(roff(re.sub(r"\[([^]]*)\]\([^)]*\)", r"\1", " ".join(para.split()))) +
                    "\n.PP\n")
        f.write(".SH KEYS\n")
        for key, default, meaning in rows:
            key = key.replace("`, `", ", ").replace("`", "")
            meaning = re.sub(r"\[([^]]*)\]\([^)]*\)", r"\1", meaning)
            f.write(f".TP\n\\fB{roff(key)}\\fR (default: {roff(default.strip())})\n"
                    f"{roff(meaning.strip())}\n")
        f.write(".SH SEE ALSO\nmagrigd(8), magrigctl(1)\n")


if __name__ == "__main__":
    {"commands": commands, "completion": completion, "config": config}[sys.argv[1]](*sys.argv[2:])
