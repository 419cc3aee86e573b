#!/usr/bin/env python3
"""A TCP relay standing in for a radio link: linkproxy.py LISTEN_PORT TARGET_PORT.

SIGUSR1 cuts the link (every connection through it is closed, new ones are refused until
restored), SIGUSR2 restores it. Used by deploy/teams.sh between a team's leaf node and the hub.
"""
import asyncio
import signal
import sys


async def main(listen: int, target: int) -> None:
    up = True
    conns: set[asyncio.StreamWriter] = set()

    async def pipe(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        try:
            while data := await r.read(65536):
                w.write(data)
                await w.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            w.close()

    async def handle(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        if not up:
            w.close()
            return
        try:
            tr, tw = await asyncio.open_connection("127.0.0.1", target)
        except OSError:
            w.close()
            return
        conns.update((w, tw))
        await asyncio.gather(pipe(r, tw), pipe(tr, w))
        conns.difference_update((w, tw))

    def cut() -> None:
        nonlocal up
        up = False
        for w in list(conns):
            w.transport.abort()
        conns.clear()

    def restore() -> None:
        nonlocal up
        up = True

    loop = asyncio.get_running_loop()
    loop.add_signal_handler(signal.SIGUSR1, cut)
    loop.add_signal_handler(signal.SIGUSR2, restore)
    server = await asyncio.start_server(handle, "127.0.0.1", listen)
    async with server:
        await server.serve_forever()


if __name__ == "__main__":
    asyncio.run(main(int(sys.argv[1]), int(sys.argv[2])))
