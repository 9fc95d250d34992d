"""Plays raspi-ballpos's side of its shared memory, in its own process (for the tests).

Written from the layout, not from magman: a SysV segment of ``count`` items
``struct`` ``fmt`` (native float32), created with IPC_CREAT (an existing
segment of the key is reused, as the tracker does) and zeroed; one SysV
semaphore with the same key, set to 1; every write takes the semaphore
(-1), copies all items, gives it back (+1).  A clean exit removes both.

Usage: ``python ballpos_tracker.py KEY COUNT FMT UNDO`` (UNDO 1: SEM_UNDO on
the writer's side, 0: as the tracker's sharemem.c, without).  Commands on
stdin, one a line, each answered ``ok`` on stdout:

``w V...``       write COUNT items (NaN allowed: ``nan``)
``hold``         take the semaphore and keep it
``release``      give it back
``run HZ V...``  write the same items at HZ until ``stop`` (a noise-free tracker)
``stop``         end ``run``
``exit``         remove the segment and the semaphore, exit
"""

import os
import struct
import sys
import threading
import time

import sysv_ipc


def main() -> None:
    key, count, fmt, undo = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4] == "1"
    item = struct.calcsize(fmt)
    shm = sysv_ipc.SharedMemory(key, sysv_ipc.IPC_CREAT, mode=0o666, size=count * item)
    shm.write(b"\x00" * (count * item), 0)
    sem = sysv_ipc.Semaphore(key, sysv_ipc.IPC_CREAT, mode=0o666)
    sem.value = 1
    sem.undo = undo
    per = len(fmt)

    def write(values: list[float]) -> None:
        data = b"".join(struct.pack(fmt, *values[i * per:(i + 1) * per]) for i in range(count))
        sem.acquire()
        try:
            shm.write(data, 0)
        finally:
            sem.release()

    running = threading.Event()
    runner = None

    def run(hz: float, values: list[float]) -> None:
        while running.is_set():
            write(values)
            time.sleep(1.0 / hz)

    print(f"ready {os.getpid()}", flush=True)
    for line in sys.stdin:
        cmd, *args = line.split()
        if cmd == "w":
            write([float(a) for a in args])
        elif cmd == "hold":
            sem.acquire()
        elif cmd == "release":
            sem.release()
        elif cmd == "run":
            running.set()
            runner = threading.Thread(target=run, args=(float(args[0]),
                                                        [float(a) for a in args[1:]]))
            runner.start()
        elif cmd == "stop":
            running.clear()
            if runner is not None:
                runner.join()
        elif cmd == "exit":
            shm.detach()
            shm.remove()
            sem.remove()
            print("ok", flush=True)
            return
        print("ok", flush=True)


if __name__ == "__main__":
    main()
