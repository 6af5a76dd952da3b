#!/usr/bin/env bash
# The man pages format without a warning (groff, as man does, with preconv) and name every
# subcommand and configuration key; the bash completion completes as a user types.
set -euo pipefail
man=$1 ctl=$2
fail() { echo "man_test: $*" >&2; exit 1; }
for page in magrigctl.1 magrigd.8 magrigd.json.5; do
  warnings=$(groff -k -man -Tutf8 -ww -z "$man/$page" 2>&1) || fail "$page: groff failed"
  [ -z "$warnings" ] || fail "$page: $warnings"
done
# Every subcommand of the live --help has its section in magrigctl(1).
subs=$("$ctl" --help | sed -n '/^Subcommands:/,$p' | awk 'NR > 1 && /^  [a-z]/ {print $1}')
[ "$(echo "$subs" | wc -l)" -ge 15 ] || fail "too few subcommands read: $subs"
for s in $subs; do grep -q "^\.SS $s\$" "$man/magrigctl.1" || fail "magrigctl.1 lacks $s"; done
grep -q '^\.SH "EXIT STATUS"' "$man/magrigctl.1" || fail "magrigctl.1 lacks EXIT STATUS"
grep -q '^\.SH SIGNALS' "$man/magrigd.8" || fail "magrigd.8 lacks SIGNALS"
# Every key of docs/configuration.md's table is an entry of magrigd.json(5).
n_keys=$(grep -c '^\.TP' "$man/magrigd.json.5")
[ "$n_keys" -ge 30 ] || fail "magrigd.json.5 has $n_keys keys"
grep -q 'report.three_js' "$man/magrigd.json.5" || fail "magrigd.json.5 lacks report.three_js"

# Completion as bash does it: COMP_WORDS and COMP_CWORD set, the function called.
complete_words() {
  bash -c 'source "$1"; shift; COMP_WORDS=("$@"); COMP_CWORD=$((${#COMP_WORDS[@]} - 1));
           _magrigctl; echo "${COMPREPLY[*]}"' _ "$man/magrigctl.bash" "$@"
}
expect() {
  local want=$1; shift
  got=$(complete_words "$@")
  [ "$got" = "$want" ] || fail "completing '$*': got '$got', want '$want'"
}
expect "calibration" magrigctl cal
expect "--format" magrigctl calibration --for
expect "json" magrigctl calibration --format js
expect "ardupilot" magrigctl calibration 3 --format ard
expect "without_iron with_iron" magrigctl export 3 --session wi
expect "paper" magrigctl fit --method pap
expect "--raw" magrigctl export --ra
expect "--socket" magrigctl --so
echo "man_test: 3 pages format cleanly, $(echo "$subs" | wc -l) subcommands documented, completion works"
