#!/bin/sh
# Make a TRIAL user/password dictionary for the router and one environment file per identity.
#
#   deploy/make-test-users.sh OUT_DIR [IDENTITY ...]
#
# Default identities: bridge viewer planner-ego planner-ego2 (the router itself needs no user).
# Writes into OUT_DIR (created), every file mode 0600:
#   zenoh-users.txt   the router's user dictionary (RISKGAME_USERS): one "identity:password" line
#   <identity>.env    RISKGAME_IDENTITY=<identity> and RISKGAME_ZENOH_PASSWORD=<its password>:
#                     `set -a; . ./<identity>.env; set +a` in a shell, or a systemd EnvironmentFile=
# Each user name IS the identity, the common name of its certificate (deploy/make-test-certs.sh
# names them the same): the router's access control admits a client only when its certificate's
# common name and its user name are the same identity.
# Passwords: 32 random hex digits, new on every run (restart every process that read the old ones).
#
# For tests and trials only: production passwords come from your own secret handling.
set -eu

if [ $# -lt 1 ] || [ "$1" = "-h" ] || [ "$1" = "--help" ]; then
    sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'
    [ $# -ge 1 ] && exit 0 || exit 2
fi

out=$1
shift
[ $# -gt 0 ] || set -- bridge viewer planner-ego planner-ego2
for id in "$@"; do
    case $id in
        *[!A-Za-z0-9._-]*|'') echo "make-test-users.sh: bad identity '$id' (letters, digits, . _ - only)" >&2; exit 2 ;;
        router) echo "make-test-users.sh: the router needs no user (it checks the others')" >&2; exit 2 ;;
    esac
done

mkdir -p "$out"
umask 077
users="$out/zenoh-users.txt"
: >"$users"
for id in "$@"; do
    password=$(od -An -N16 -tx1 /dev/urandom | tr -d ' \n')
    [ ${#password} -eq 32 ] || { echo "make-test-users.sh: could not read /dev/urandom" >&2; exit 1; }
    printf '%s:%s\n' "$id" "$password" >>"$users"
    printf 'RISKGAME_IDENTITY=%s\nRISKGAME_ZENOH_PASSWORD=%s\n' "$id" "$password" >"$out/$id.env"
done
chmod 600 "$users"
echo "make-test-users.sh: users $* in $users, one <identity>.env each in $out"
