"""The hardware-in-the-loop rig: a QEMU (TCG) guest with a real Linux input stack (xHCI +
usbhid + evdev), three USB mice and a USB keyboard, driven from the host.

- :mod:`hil.prerequisites`: what the rig needs here (QEMU, the kernel cache, an interpreter
  the guest can see) and where its files lie;
- :mod:`hil.guest`: the guest's machine and its lifecycle (boot, the agent's hello, shutdown);
- :mod:`hil.qmp`, :mod:`hil.agent_client`: the host's clients of QEMU's monitor and of the
  guest's RPC agent (:mod:`hil.guest_agent` is the agent itself, run in the guest);
- :mod:`hil.injection`: motion into one mouse, its unplug and replug;
- :mod:`hil.timeline`: a whole report stream played on an elastic time line;
- :mod:`hil.disturbance`: when a failed check is the rig's fault, not trimouse's;
- :mod:`hil.recorder_scenario`, :mod:`hil.motion_scenario`: the two guest boots the HIL
  tests check, and the modules that plan and analyse the motion run.

The rig's fixtures are in ``tests/conftest.py``; ``tests/hil/setup.sh`` prepares the cache.
"""
