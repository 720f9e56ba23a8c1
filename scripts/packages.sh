# Sourced first by the scripts that need Debian packages (qemu-m4.sh,
# build-viewer.sh, viewer-test.sh, tune-test.sh).
#
# `script_options SCRIPT USAGE PACKAGES ARG...`: the options they all take.
# --install sets $INSTALL to `yes' (as SFCOMP_INSTALL=yes does), --packages
# prints PACKAGES, -h/--help the script's header comment (both exit 0);
# anything else is refused with USAGE (exit 2).
#
# `ensure_packages SCRIPT PACKAGE...` installs the missing ones only with the
# user's consent. $INSTALL is `yes' (install without asking) or empty (ask on
# a terminal; without one, print the apt-get command and stop).
script_options() {
  local script=$1 usage=$2 packages=$3
  shift 3
  INSTALL=${SFCOMP_INSTALL:-}
  while (($#)); do
    case $1 in
      --install) INSTALL=yes ;;
      --packages)
        echo "$packages"
        exit 0
        ;;
      -h | --help)
        sed -n '2,/^# Usage/p' "$0" | sed 's/^# \{0,1\}//'
        exit 0
        ;;
      *)
        echo "$script: unknown argument \`$1' (usage: $usage)" >&2
        exit 2
        ;;
    esac
    shift
  done
  check_install "$script"
}

# `check_install SCRIPT`: $INSTALL must be `yes' or empty (exit 2 otherwise).
check_install() {
  if [[ -n ${INSTALL:-} && $INSTALL != yes ]]; then
    echo "$1: SFCOMP_INSTALL must be \`yes' or unset, not \`$INSTALL'" >&2
    exit 2
  fi
}

ensure_packages() {
  local script=$1
  shift
  local missing=() p
  for p in "$@"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'ok installed' || missing+=("$p")
  done
  ((${#missing[@]})) || return 0
  local sudo=()
  [[ $(id -u) == 0 ]] || sudo=(sudo)
  local as=${sudo[*]:+sudo }
  local cmd="${as}apt-get update && ${as}apt-get install --no-install-recommends ${missing[*]}"
  printf '\n== %s: missing Debian packages: %s\n' "$script" "${missing[*]}"
  echo "To install them this script runs: $cmd"
  case ${INSTALL:-} in
    yes) ;;
    *)
      if [[ -t 0 ]]; then
        local answer
        read -r -p "Install them now? [y/N] " answer || answer=
        if [[ ! $answer =~ ^[yY]([eE][sS])?$ ]]; then
          echo "Nothing installed. Run the command above yourself, then this script again." >&2
          exit 1
        fi
      else
        echo "FAIL: missing packages, no terminal to ask on and no opt-in to install them." >&2
        echo "Install them yourself:  $cmd" >&2
        echo "or let this script install them:  bash scripts/$script --install  (or SFCOMP_INSTALL=yes)" >&2
        exit 1
      fi
      ;;
  esac
  printf '\n== %s: installing %s\n' "$script" "${missing[*]}"
  local log
  log=$(mktemp)
  if ! { "${sudo[@]}" apt-get update -qq &&
    DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -qq --no-install-recommends \
      "${missing[@]}"; } >"$log" 2>&1; then
    cat "$log" >&2
    echo "FAIL: apt-get could not install ${missing[*]}" >&2
    exit 1
  fi
  rm -f "$log"
}

# `sfcomp_binary`: sets and exports $SFCOMP, the sfcomp binary a script runs:
# $SFCOMP itself where the caller names one (.ci/run passes the binary its
# test step built, so that no script builds the trainer again in another
# feature set), else this tree's `cargo build -p sfcomp-trainer --bin sfcomp`.
sfcomp_binary() {
  if [[ -n ${SFCOMP:-} ]]; then
    if [[ ! -x $SFCOMP ]]; then
      echo "SFCOMP=$SFCOMP is not an executable file (unset it to build sfcomp here)" >&2
      exit 2
    fi
  else
    cargo build -q -p sfcomp-trainer --bin sfcomp
    SFCOMP=$ROOT/target/debug/sfcomp
  fi
  export SFCOMP
}
