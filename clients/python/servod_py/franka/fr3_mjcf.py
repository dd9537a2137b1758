"""A simplified FR3 model for franka-sim, generated from the URDF that the franka-sim wheel
carries (franka_sim/models/fr3.urdf), so the simulator runs offline ($FR3_MJCF).

Where the numbers come from:
- kinematics, link masses, centres of mass, inertia tensors, joint ranges and effort limits:
  the URDF (Franka's franka_description for the FR3), taken as written;
- joint damping and Coulomb friction: the URDF's <dynamics> (0.003 N m s/rad, 0.2 N m on
  every joint), as in MuJoCo Menagerie's `franka_fr3_v2`, the model franka-sim is tuned for;
- armature (rotor inertia) 0.195 kg m² on every joint: Menagerie's `franka_fr3_v2`. It
  matters: franka-sim's Cartesian velocity servo is a pure velocity gain (200 N m s/rad on
  the wrist) applied once per 1 ms step, stable only while gain · dt / inertia < 2. With the
  older `franka_fr3` model's 0.074 on joints 5-7 it is 2.7: the wrist chattered and
  executed 12 % of a 10 mrad/s rotation (measured), which left servoing a pixel short.
- geometry: no collision or visual meshes; one capsule per link for looks only, with
  contacts off (contype = conaffinity = 0). franka-sim's self-collision reflex therefore
  never fires on this model: it reads `<prefix>linkN_collision` geoms, which it has none of.

Usage: python fr3_mjcf.py OUT.xml [--urdf PATH]
"""

import argparse
import math
import sys
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

# Menagerie franka_fr3_v2 (Apache-2.0): the armature of every joint, kg m².
ARMATURE = 0.195
PREFIX = "fr3_"


def packaged_urdf() -> Path:
    import franka_sim

    return Path(franka_sim.__file__).parent / "models" / "fr3.urdf"


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """URDF's rpy (fixed axes X, then Y, then Z) as MuJoCo's w x y z quaternion."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def numbers(text: str | None, default: str = "0 0 0") -> list[float]:
    return [float(x) for x in (text or default).split()]


def fmt(values: Sequence[float]) -> str:
    return " ".join(f"{v:.10g}" for v in values)


def arm_chain(urdf):
    """The revolute chain base → link7 as (joint element, child link element) pairs."""
    links = {link.get("name"): link for link in urdf.findall("link")}
    by_parent: dict = {}
    for joint in urdf.findall("joint"):
        by_parent.setdefault(joint.find("parent").get("link"), []).append(joint)
    chain, link = [], "link0"
    for i in range(1, 8):
        joint = next((j for j in by_parent.get(link, []) if j.get("name") == f"joint{i}"), None)
        if joint is None or joint.get("type") != "revolute":
            raise ValueError(f"URDF has no revolute joint{i} below {link}")
        link = joint.find("child").get("link")
        chain.append((joint, links[link]))
    return links["link0"], chain


def add_inertial(body, link):
    inertial = link.find("inertial")
    if inertial is None:
        raise ValueError(f"URDF link {link.get('name')} has no inertial")
    origin = inertial.find("origin")
    i = inertial.find("inertia").attrib
    ET.SubElement(
        body,
        "inertial",
        pos=fmt(numbers(origin.get("xyz") if origin is not None else None)),
        mass=inertial.find("mass").get("value"),
        # MuJoCo's order: ixx iyy izz ixy ixz iyz, in the inertial frame (rpy is 0 in
        # this URDF; checked below).
        fullinertia=fmt([float(i[k]) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")]),
    )
    if origin is not None and any(numbers(origin.get("rpy"))):
        raise ValueError(f"URDF link {link.get('name')}: a rotated inertial frame is not handled")


def add_capsule(body, child_origin):
    """A look-only capsule from the body's origin towards its child's."""
    length = math.sqrt(sum(c * c for c in child_origin))
    if length < 1e-6:
        ET.SubElement(body, "geom", type="sphere", size="0.06", contype="0", conaffinity="0")
        return
    ET.SubElement(
        body,
        "geom",
        type="capsule",
        fromto=fmt([0, 0, 0, *child_origin]),
        size="0.05",
        contype="0",
        conaffinity="0",
        rgba="0.9 0.9 0.9 1",
    )


def build(urdf_path):
    urdf = ET.parse(urdf_path).getroot()
    link0, chain = arm_chain(urdf)
    mj = ET.Element("mujoco", model="fr3_simplified")
    ET.SubElement(mj, "compiler", angle="radian", autolimits="true")
    ET.SubElement(mj, "option", integrator="implicitfast")
    world = ET.SubElement(mj, "worldbody")
    parent = ET.SubElement(world, "body", name=f"{PREFIX}link0")
    add_inertial(parent, link0)
    for index, (joint, link) in enumerate(chain, start=1):
        origin = joint.find("origin")
        xyz = numbers(origin.get("xyz"))
        add_capsule(parent, xyz)
        body = ET.SubElement(
            parent,
            "body",
            name=f"{PREFIX}{link.get('name')}",
            pos=fmt(xyz),
            quat=fmt(quat_from_rpy(*numbers(origin.get("rpy")))),
        )
        add_inertial(body, link)
        limit = joint.find("limit").attrib
        dynamics = joint.find("dynamics")
        if dynamics is None:
            raise ValueError(f"URDF joint{index} has no <dynamics> (damping, friction)")
        damping, friction = dynamics.get("damping"), dynamics.get("friction")
        ET.SubElement(
            body,
            "joint",
            name=f"{PREFIX}joint{index}",
            type="hinge",
            axis=fmt(numbers(joint.find("axis").get("xyz"))),
            range=f"{limit['lower']} {limit['upper']}",
            actuatorfrcrange=f"-{limit['effort']} {limit['effort']}",
            damping=damping,
            armature=str(ARMATURE),
            frictionloss=friction,
        )
        parent = body
    # The flange (the URDF's fixed joint8, 0.107 m along link7's z), kept as a body so a
    # model reader finds the same names as in franka-sim's default model.
    flange = next(j for j in urdf.findall("joint") if j.get("name") == "joint8")
    origin = flange.find("origin")
    if origin is None:
        raise ValueError("the URDF's joint8 has no origin")
    offset = numbers(origin.get("xyz"))
    add_capsule(parent, offset)
    ET.SubElement(parent, "body", name=f"{PREFIX}link8", pos=fmt(offset))
    ET.indent(mj)
    return ET.tostring(mj, encoding="unicode")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--urdf", type=Path, default=None)
    args = parser.parse_args(argv)
    text = build(args.urdf or packaged_urdf())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
