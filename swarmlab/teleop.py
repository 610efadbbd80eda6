"""`./swarm teleop`: drive one robot by hand from the keyboard (real-time world).

    ./swarm teleop --robot 0 [--domain N] [--speed 0.2] [--turn 2.0]

Publishes geometry_msgs/Twist on /robot_<i>/cmd_vel, as ROS's teleop_twist_keyboard does
(its keys, a subset), 10 times a second: a real-time world stops a robot whose commands
stop (`command_expiry`). Written here because no teleop package installs from the
registries this lab uses. Keys (a key sets the motion until another key):

    u i o      forward-left  forward  forward-right      (also w: forward)
    j k l      turn left     stop     turn right         (also a, d; space: stop)
    m , .      back-left     back     back-right         (also s: back)
    + / -      speed up / slow down by 10 %              q or Ctrl-C: quit

With stdin a terminal it reads single keys (raw mode, restored on exit); otherwise (a pipe,
a test) one byte at a time. Watch it in the live view (`./swarm view`).
"""

from __future__ import annotations

import argparse
import os
import select
import signal
import sys
import termios
import time
import tty
from dataclasses import dataclass

__all__ = ["KEYS", "Motion", "add_teleop_arguments", "teleop_main"]

# key -> (linear, angular) direction, as teleop_twist_keyboard's moveBindings
KEYS: dict[str, tuple[int, int]] = {
    "i": (1, 0), "w": (1, 0), "o": (1, -1), "u": (1, 1),
    "j": (0, 1), "a": (0, 1), "l": (0, -1), "d": (0, -1),
    ",": (-1, 0), "s": (-1, 0), ".": (-1, 1), "m": (-1, -1),
    "k": (0, 0), " ": (0, 0),
}
QUIT = {"q", "\x03", "\x04"}


@dataclass
class Motion:
    """The command the keys asked for so far."""

    speed: float = 0.2  # m/s
    turn: float = 2.0  # rad/s
    linear: int = 0
    angular: int = 0

    def key(self, key: str) -> bool:
        """Apply one key; False when it asks to quit. Unknown keys change nothing."""
        if key in QUIT:
            return False
        if key in KEYS:
            self.linear, self.angular = KEYS[key]
        elif key in "+=":
            self.speed, self.turn = self.speed * 1.1, self.turn * 1.1
        elif key == "-":
            self.speed, self.turn = self.speed / 1.1, self.turn / 1.1
        return True

    def twist(self) -> tuple[float, float]:
        """(linear.x m/s, angular.z rad/s)."""
        return self.linear * self.speed, self.angular * self.turn


def add_teleop_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", type=int, default=0, help="the robot to drive (default 0)")
    p.add_argument("--domain", type=int, default=None,
                   help="ROS_DOMAIN_ID of the world (default: the environment's)")
    p.add_argument("--speed", type=float, default=0.2, help="m/s forward (default 0.2)")
    p.add_argument("--turn", type=float, default=2.0, help="rad/s turning (default 2.0)")


def teleop_main(args: argparse.Namespace) -> int:
    if not 0 <= args.robot < 64:
        print(f"swarm teleop: --robot {args.robot}: expected 0 to 63", file=sys.stderr)
        return 2
    for name in ("speed", "turn"):
        v = getattr(args, name)
        if not 0 < v <= 10:
            print(f"swarm teleop: --{name} {v}: expected a positive number up to 10",
                  file=sys.stderr)
            return 2
    import rclpy
    from geometry_msgs.msg import Twist
    from rclpy.signals import SignalHandlerOptions

    from swarm_ros.process import wait_acked
    from swarm_ros.topics import cmd_vel_topic

    def _quit(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _quit)
    rclpy.init(domain_id=args.domain, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f"teleop_{args.robot}", start_parameter_services=False)
    pub = node.create_publisher(Twist, cmd_vel_topic(args.robot), 10)
    motion = Motion(speed=args.speed, turn=args.turn)
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd) if os.isatty(fd) else None
    print(f"[teleop] driving robot {args.robot} on {cmd_vel_topic(args.robot)}: i/w forward, "
          f"j/a l/d turn, ,/s back, k/space stop, +/- speed, q quit", flush=True)
    try:
        if saved is not None:
            tty.setcbreak(fd)
        going = True
        next_send = 0.0
        while going:
            if select.select([fd], [], [], max(0.0, next_send - time.monotonic()))[0]:
                data = os.read(fd, 16).decode(errors="replace")
                if not data:  # end of input: stop the robot and quit
                    break
                going = all(motion.key(k) for k in data)
            if time.monotonic() >= next_send or not going:
                msg = Twist()
                msg.linear.x, msg.angular.z = motion.twist() if going else (0.0, 0.0)
                pub.publish(msg)
                next_send = time.monotonic() + 0.1
    except KeyboardInterrupt:
        pass
    finally:
        if saved is not None:
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)
        pub.publish(Twist())  # leave it standing
        wait_acked([pub], 1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
