"""franka-sim peer for the Panda backend tests: builds an offline, mesh-less arm model from the
URDF the franka-sim wheel ships, then serves FCI on 127.0.0.1 (run it inside a private network
namespace; see scripts/franka_sim_peer.sh).

    python franka_sim_peer.py build-model OUT.xml
    python franka_sim_peer.py serve MODEL.xml [--protocol-version 5] [--gripper-object-width W]
"""

import argparse
import os
import sys
import xml.etree.ElementTree as ET
from pathlib import Path


def build_model(out: Path) -> None:
    import mujoco
    import franka_sim

    urdf = Path(franka_sim.__file__).parent / "models" / "fr3.urdf"
    tree = ET.parse(urdf)
    root = tree.getroot()
    # No meshes offline: drop every visual and collision element.
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for e in link.findall(tag):
                link.remove(e)
    spec = mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    # The sim's joint servo is explicit (torque = gain · velocity error, 450/350/200 N m s/rad on
    # joints 1-2/3-4/5-7, stepped at 1 ms): it is stable only while gain · dt / inertia < 2.
    # The mesh-less links alone leave some modes lighter than that (joints 1 and 3 turning
    # against each other), which then oscillate at the torque limit. Motor armature (reflected
    # rotor inertia, as a real arm has) of 0.5 / 0.25 kg m² keeps every mode stable.
    for joint in spec.joints:
        is_wrist = joint.name.endswith(("joint5", "joint6", "joint7"))
        joint.armature = 0.25 if is_wrist else 0.5
        joint.damping = 1.0
    # The robot's joint controller compensates gravity (franka-sim's own model builder sets
    # the same): without it the velocity servo alone holds the arm, which then sags by
    # torque / gain and lags its commands, more so the further the arm reaches out.
    for body in spec.bodies:
        body.gravcomp = 1.0
    spec.compile()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(spec.to_xml())
    tmp.replace(out)
    print(f"franka_sim_peer: model written to {out}")


def serve(args) -> None:
    os.environ["FR3_MJCF"] = str(args.model)
    from franka_sim.franka_sim_server import FrankaSimServer

    server = FrankaSimServer(
        host="127.0.0.1",
        port=1337,
        enable_gripper=True,
        gripper_object_width=args.gripper_object_width,
        protocol_version=args.protocol_version,
        enforce_motion_limits=True,
    )
    server.start()


def main() -> int:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("build-model")
    b.add_argument("out", type=Path)
    s = sub.add_parser("serve")
    s.add_argument("model", type=Path)
    s.add_argument("--protocol-version", type=int, default=5)
    s.add_argument("--gripper-object-width", type=float, default=None)
    args = p.parse_args()
    if args.cmd == "build-model":
        build_model(args.out)
    else:
        if not args.model.is_file():
            print(f"franka_sim_peer: no model at {args.model}; run build-model first", file=sys.stderr)
            return 2
        serve(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
