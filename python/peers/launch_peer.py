"""Runs one command the way ROS 2's launch runs an `executable` with `emulate_tty: true`, with
the library launch itself uses for it: osrf_pycommon's `async_execute_process(...,
emulate_tty=True, stderr_to_stdout=False)` (launch/actions/execute_local.py). The child's
standard output and error are then a pty each, and its standard input is this process's own.
ROS 2's `launch` package is not on PyPI; osrf_pycommon is.

  launch_peer.py --timeout S -- COMMAND [ARG ...]
      each line the child writes, prefixed `[stdout] ` or `[stderr] `, then `exit CODE`;
      after S seconds the child is killed and this exits 3 (`timeout`).
"""

import argparse
import asyncio
import sys

from osrf_pycommon.process_utils import AsyncSubprocessProtocol, async_execute_process


class Lines(AsyncSubprocessProtocol):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.pending = {"stdout": b"", "stderr": b""}

    def _received(self, source, data):
        text = self.pending[source] + data
        *lines, self.pending[source] = text.split(b"\n")
        for line in lines:
            self._print(source, line)

    def _print(self, source, line):
        sys.stdout.write(f"[{source}] {line.decode(errors='replace').rstrip(chr(13))}\n")
        sys.stdout.flush()

    def on_stdout_received(self, data):
        self._received("stdout", data)

    def on_stderr_received(self, data):
        self._received("stderr", data)

    def on_process_exited(self, returncode):
        for source, rest in self.pending.items():
            if rest:
                self._print(source, rest)
        super().on_process_exited(returncode)


async def main(timeout_s, cmd):
    transport, protocol = await async_execute_process(
        Lines, cmd=cmd, emulate_tty=True, stderr_to_stdout=False
    )
    try:
        code = await asyncio.wait_for(protocol.complete, timeout_s)
    except asyncio.TimeoutError:
        transport.kill()
        print("timeout", flush=True)
        return 3
    print(f"exit {code}", flush=True)
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--timeout", type=float, required=True)
    p.add_argument("cmd", nargs=argparse.REMAINDER)
    a = p.parse_args()
    cmd = a.cmd[1:] if a.cmd[:1] == ["--"] else a.cmd
    sys.exit(asyncio.run(main(a.timeout, cmd)))
