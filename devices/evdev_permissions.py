"""The one-line answer to "permission denied" on an evdev node: its group and mode, whether
you are in that group, and the udev rule to install (``devices/udev/70-trimouse.rules``)."""

from __future__ import annotations

import grp
import os
import pwd
import stat
from pathlib import Path

UDEV_RULE_PATH = Path(__file__).resolve().parent / "udev" / "70-trimouse.rules"


def permission_message(node: str) -> str:
    """One line: the node, its owner group and mode, whether we are in it, the rule to install."""
    try:
        st = os.stat(node)
        mode = stat.S_IMODE(st.st_mode)
        try:
            group = grp.getgrgid(st.st_gid).gr_name
        except KeyError:
            group = str(st.st_gid)
        try:
            owner = pwd.getpwuid(st.st_uid).pw_name
        except KeyError:
            owner = str(st.st_uid)
        member = st.st_gid in os.getgroups() or st.st_gid == os.getegid()
        not_ = "" if member else "NOT "
        who = f"owner {owner}:{group} mode {mode:04o}; you are {not_}in group {group}"
        if member:
            who += " (log in again if you were added recently)"
    except OSError:
        who = "cannot stat it"
    return (
        f"permission denied ({who}); install the udev rule: sudo install -m 644 "
        f"{UDEV_RULE_PATH} /etc/udev/rules.d/ && sudo groupadd -f trimouse && sudo usermod -aG "
        f"trimouse $USER && sudo udevadm control --reload && sudo udevadm trigger "
        f"--subsystem-match=input, then log in again"
    )
