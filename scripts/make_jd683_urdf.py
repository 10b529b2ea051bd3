"""Generate ``urdf/jd683_nsl.urdf``: the John Deere 683 NSL front loader of the thesis.

Sources: masses, CoGs and Θy from Table A.2 (counts from Table A.1), dimensions from Table A.3,
IMU positions/mounting angles from Table A.4, cylinder diameters from Table A.5.

Decoding Table A.3 without its figure (side view, x forward, z up, K2 origin on the J1 axis):

* (x_o, y_o) = (0.415, 0.991) and (x_u, y_u) = (0.600, 0.621) are J1 and the boom-cylinder base
  pin on the mast; |J1 − base| = 0.4137 m ≈ A = 0.415 m. The base sits 0.185 m ahead of and
  0.370 m below J1 (we use the A-scaled direction so that |J1 − base| = A exactly).
* B = 1.160 m (J1 → boom-cylinder mount on the boom), N = 2.950 m (J1 → J2) and S = 1.913 m
  (mount → J2) put the mount 21.0° *above* the J1→J2 chord (a gooseneck boom lies above its
  chord; Table A.2's boom CoG has z = +0.395 m in K3). The boom chord then runs from −39.4°
  (0.915 m) to +53.7° (1.495 m) of elevation.
* P = 0.229 m is J2 → tipping-link (O-link) pivot on the boom. The hypothesis U = |J1 − pivot|
  = 2.724 m puts the pivot 8.9° off the chord, but then the bucket four-bar (O = 0.350,
  I = 0.250, K = 0.227 m) cannot assemble at the rollback end (1.135 m): it needs the O-link
  110.96° off the pivot→J2 line, the toggle limit is 109.15°. We place the pivot 15° below the
  chord instead (|J1 − pivot| = 2.7294 m, +5.4 mm against U), leaving 4.5° of margin.
* G = 1.590 m (J1 → bucket-cylinder base on the boom) and R = 1.413 m (base → O-pivot) fix the
  bucket-cylinder base above the chord; O = 0.350 m is the O-link pivot → IO pin (the bucket
  cylinder rod, the O-link and the I-link meet in the IO pin, Table A.1 ``pinIO``).
* K = 0.227 m is J2 → I-link pin on the tool carrier; we put it at 60° elevation in K4 (not in
  the thesis) so that the tool carrier sweeps −74° (rollback) … +113° (dump) against the boom.
* T = 1.700 m has no decoding that fits; it is not used.

Inertias: Table A.2 gives Θy only. Cylinder Θy values are about the whole actuator's CoG
(Θmax − Θmin equals the parallel-axis shift of the rod to 0.1 %); Θa + Θb is split between
barrel and rod in proportion to slender-rod estimates. The other principal moments are box
estimates (noted per link). The rod frames have their origin at the rod eye, x towards the base
(Table A.2's rod CoG then matches min and max stroke to the mm).

Run ``python scripts/make_jd683_urdf.py`` to rewrite the URDF (helpers in ``scripts/urdf_tools.py``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from urdf_tools import close_extension, cyl_visual, elev, inertial, joint, link, rot, tri, xz

# ---- Table A.3 ----
A, B, G, I, K, N, O, P, R, S, U = 0.415, 1.160, 1.590, 0.250, 0.227, 2.950, 0.350, 0.229, 1.413, 1.913, 2.724
STROKE_BM = (0.915, 1.495)
STROKE_BU = (1.135, 1.665)
O_PIVOT_BELOW_CHORD_DEG = 15.0  # our choice, see module docstring
K_PIN_ELEVATION_DEG = 60.0  # our choice
HALF_WIDTH = 0.55  # lateral position of boom arms, cylinders and linkage [m] (estimate)
PAYLOAD_POINT_K4 = (0.60, 0.0, 0.05)  # assumed payload CoG on the tool carrier (4.2.2.1)


# ---- geometry in the side view: (x, z) in K2 (chassis) and K3 (boom) ----
base_dir = np.array([0.185, -0.370])
BM_BASE_K2 = A * base_dir / np.linalg.norm(base_dir)
ang_mount = tri(B, N, S)  # 21.0°
BM_MOUNT_K3 = B * np.array([math.cos(ang_mount), math.sin(ang_mount)])
J2_K3 = np.array([N, 0.0])
pd = math.radians(O_PIVOT_BELOW_CHORD_DEG)
OP_K3 = J2_K3 + P * np.array([-math.cos(pd), -math.sin(pd)])
U_eff = float(np.linalg.norm(OP_K3))
BU_BASE_K3 = G * np.array([math.cos(elev(OP_K3) + tri(G, U_eff, R)), math.sin(elev(OP_K3) + tri(G, U_eff, R))])
ke = math.radians(K_PIN_ELEVATION_DEG)
KPIN_K4 = K * np.array([math.cos(ke), math.sin(ke)])


def boom_elevation(z1: float) -> float:
    """Boom chord elevation for boom-cylinder length z1 (law of cosines, eq. 3.20 inverted)."""
    return elev(BM_BASE_K2) + tri(A, B, z1) - ang_mount


def bucket_linkage(z2: float):
    """O-link direction, IO pin and tool-carrier rotation (against the boom) for length z2."""
    beta = elev(BU_BASE_K3 - OP_K3) - tri(R, O, z2)
    io = OP_K3 + O * np.array([math.cos(beta), math.sin(beta)])
    d = float(np.linalg.norm(io - J2_K3))
    kdir = elev(io - J2_K3) - tri(K, d, I)  # lower branch
    phi4 = ke - kdir  # thesis sign: positive = tool turns down (dump)
    return beta, io, phi4


# ---- Table A.2 (+ counts of Table A.1) ----
M_BM, COG_BM, TH_BM = 341.8, (1.5240, 0.0, 0.3950), 166.20951
M_BU, COG_BU, TH_BU = 77.5, (0.1465, 0.0, -0.1050), 1.47337
M_I, COG_I, TH_I = 4.40, (0.1380, 0.0, -0.0140), 0.02194
M_O, COG_O, TH_O = 3.45, (0.1750, 0.0, 0.0525), 0.04206
M_PIN_IO = 0.75
M_BMCYL, X_BMCYL, M_BMROD, X_BMROD = 14.15, 0.4100, 11.5, 0.4160
M_BUCYL, X_BUCYL, M_BUROD, X_BUROD = 10.38, 0.3920, 13.02, 0.5130
TH_BM_ACT_MIN, TH_BU_ACT_MIN = 1.83430, 2.39591


def split_actuator_inertia(m_cyl, x_cyl, m_rod, x_rod, stroke_min, theta_min):
    """Split Table A.2's actuator Θ (about the actuator CoG at min stroke) into barrel and rod."""
    x_rod_cyl = stroke_min - x_rod  # rod CoG in the barrel frame
    xc = (m_cyl * x_cyl + m_rod * x_rod_cyl) / (m_cyl + m_rod)
    own = theta_min - m_cyl * (x_cyl - xc) ** 2 - m_rod * (x_rod_cyl - xc) ** 2
    est_cyl = m_cyl * (2 * x_cyl) ** 2 / 12
    est_rod = m_rod * (2 * x_rod) ** 2 / 12
    return own * est_cyl / (est_cyl + est_rod), own * est_rod / (est_cyl + est_rod)


TH_BMCYL, TH_BMROD = split_actuator_inertia(M_BMCYL, X_BMCYL, M_BMROD, X_BMROD, STROKE_BM[0], TH_BM_ACT_MIN)
TH_BUCYL, TH_BUROD = split_actuator_inertia(M_BUCYL, X_BUCYL, M_BUROD, X_BUROD, STROKE_BU[0], TH_BU_ACT_MIN)


def build() -> str:
    bm_el = (boom_elevation(STROKE_BM[0]), boom_elevation(STROKE_BM[1]))
    phi4 = (bucket_linkage(STROKE_BU[0])[2], bucket_linkage(STROKE_BU[1])[2])
    j1_lim = (-bm_el[1] - 0.02, -bm_el[0] + 0.02)  # J1 angle = −elevation
    j2_lim = (phi4[0] - 0.02, phi4[1] + 0.02)
    out = ["<?xml version=\"1.0\"?>\n", "<!-- generated by scripts/make_jd683_urdf.py; see its docstring for every decoding choice -->\n"]
    out.append("<robot name=\"jd683_nsl\">\n")
    # chassis: the tractor (John Deere 6534) as the loader's carrier; nominal values (estimates)
    out.append(link("chassis", inertial(5200.0, (-1.20, 0.0, -0.90), 2600.0, 7400.0, 7000.0,
                                       "tractor 6534 incl. mast brackets: nominal mass, CoG and inertia are estimates")))
    # boom
    out.append(link("boom", inertial(M_BM, COG_BM, 106.0, TH_BM, 268.0,
                                    "Table A.2 BM w/o quick coupler; Ixx, Izz: two arms at +-0.55 m (estimate)")))
    out.append(joint("J1", "revolute", "chassis", "boom", limit=j1_lim))
    out.append(link("tool_carrier", inertial(M_BU, COG_BU, 10.0, TH_BU, 10.0,
                                            "Table A.2 BU incl. pins; Ixx, Izz: 1.2 m wide frame (estimate)")))
    out.append(joint("J2", "revolute", "boom", "tool_carrier", xyz=xz(J2_K3), limit=j2_lim))
    out.append(link("payload_point"))
    out.append(joint("payload_point_fix", "fixed", "tool_carrier", "payload_point", xyz=PAYLOAD_POINT_K4))
    for side, sy in (("l", 1.0), ("r", -1.0)):
        y = sy * HALF_WIDTH
        # boom cylinder: barrel on the chassis, rod eye to the boom mount
        out.append(link(f"boom_cyl_{side}", inertial(M_BMCYL, (X_BMCYL, 0, 0), 0.03, TH_BMCYL, TH_BMCYL,
                                                      "Table A.2 cyl BM; Theta split barrel/rod (see script)"),
                        cyl_visual(0.85, 0.05, "0.2 0.2 0.2 1")))
        out.append(joint(f"boom_cyl_{side}_base", "revolute", "chassis", f"boom_cyl_{side}", xyz=xz(BM_BASE_K2, y),
                         limit=(-math.pi, math.pi)))
        out.append(link(f"boom_rod_{side}", inertial(M_BMROD, (X_BMROD, 0, 0), 0.003, TH_BMROD, TH_BMROD,
                                                      "Table A.2 rod BM, frame origin at the rod eye, x to the base"),
                        cyl_visual(0.83, 0.02, "0.8 0.8 0.8 1")))
        out.append(joint(f"boom_cyl_{side}_stroke", "prismatic", f"boom_cyl_{side}", f"boom_rod_{side}",
                         rpy=(0, math.pi, 0), axis=(-1, 0, 0), limit=STROKE_BM))
        out.append(link(f"boom_rod_{side}_eye"))
        out.append(joint(f"boom_rod_{side}_eye_fix", "fixed", f"boom_rod_{side}", f"boom_rod_{side}_eye"))
        out.append(link(f"boom_mount_{side}"))
        out.append(joint(f"boom_mount_{side}_fix", "fixed", "boom", f"boom_mount_{side}", xyz=xz(BM_MOUNT_K3, y)))
        # bucket cylinder: barrel on the boom, rod eye to the IO pin
        out.append(link(f"bucket_cyl_{side}", inertial(M_BUCYL, (X_BUCYL, 0, 0), 0.02, TH_BUCYL, TH_BUCYL,
                                                        "Table A.2 cyl BU; Theta split barrel/rod (see script)"),
                        cyl_visual(0.8, 0.045, "0.2 0.2 0.2 1")))
        out.append(joint(f"bucket_cyl_{side}_base", "revolute", "boom", f"bucket_cyl_{side}", xyz=xz(BU_BASE_K3, y),
                         limit=(-math.pi, math.pi)))
        out.append(link(f"bucket_rod_{side}", inertial(M_BUROD, (X_BUROD, 0, 0), 0.003, TH_BUROD, TH_BUROD,
                                                        "Table A.2 rod BU, frame origin at the rod eye, x to the base"),
                        cyl_visual(1.03, 0.02, "0.8 0.8 0.8 1")))
        out.append(joint(f"bucket_cyl_{side}_stroke", "prismatic", f"bucket_cyl_{side}", f"bucket_rod_{side}",
                         rpy=(0, math.pi, 0), axis=(-1, 0, 0), limit=STROKE_BU))
        out.append(link(f"bucket_rod_{side}_eye"))
        out.append(joint(f"bucket_rod_{side}_eye_fix", "fixed", f"bucket_rod_{side}", f"bucket_rod_{side}_eye"))
        # O-links (two plates per side) with the IO pin, pivot on the boom
        out.append(link(f"o_link_{side}", inertial(M_O, (COG_O[0], -0.04 * sy, COG_O[2]), 0.002, TH_O, 0.0405,
                                                   "Table A.2 O-link, inner plate (Ixx, Izz estimated)")))
        out.append(joint(f"o_link_{side}_pivot", "revolute", "boom", f"o_link_{side}", xyz=xz(OP_K3, y),
                         limit=(-math.pi, math.pi)))
        out.append(link(f"o_link_{side}_outer", inertial(M_O, (COG_O[0], 0.04 * sy, COG_O[2]), 0.002, TH_O, 0.0405,
                                                         "Table A.2 O-link, outer plate")))
        out.append(joint(f"o_link_{side}_outer_fix", "fixed", f"o_link_{side}", f"o_link_{side}_outer"))
        out.append(link(f"pin_io_{side}", inertial(M_PIN_IO, (0, 0, 0), 0.00148, 0.00015, 0.00148,
                                                   "Table A.2 pinIO (0.75 kg), frame at the IO pin")))
        out.append(joint(f"pin_io_{side}_fix", "fixed", f"o_link_{side}", f"pin_io_{side}", xyz=(O, 0, 0)))
        # I-link: from the K pin on the tool carrier to the IO pin
        out.append(link(f"i_link_{side}", inertial(M_I, COG_I, 0.001, TH_I, 0.0215, "Table A.2 I-link (Ixx, Izz estimated)")))
        out.append(joint(f"i_link_{side}_pin", "revolute", "tool_carrier", f"i_link_{side}", xyz=xz(KPIN_K4, y),
                         limit=(-math.pi, math.pi)))
        out.append(link(f"i_link_{side}_end"))
        out.append(joint(f"i_link_{side}_end_fix", "fixed", f"i_link_{side}", f"i_link_{side}_end", xyz=(I, 0, 0)))
    # IMUs (Table A.4): frame axes are the sensor axes, v_part = R_y(-mount) v_sensor (eq. 3.4)
    for name, parent, pos, mount in (("s2", "chassis", (-0.246, -0.535, -0.640), -0.0074),
                                     ("s3", "boom", (0.513, -0.574, 0.317), 0.5744),
                                     ("s4", "tool_carrier", (0.118, -0.442, -0.030), -1.0144)):
        out.append(link(f"imu_{name}"))
        out.append(joint(f"imu_{name}_fix", "fixed", parent, f"imu_{name}", xyz=pos, rpy=(0, -mount, 0)))

    # ---- the extension ----
    ext = ["  <dynweisys version=\"1\">\n",
           "    <machine capacity=\"2000\" description=\"John Deere 683 NSL front loader on a 6534 tractor (thesis)\"/>\n",
           "    <independent j1=\"J1\" j2=\"J2\"/>\n"]
    for side in ("l", "r"):
        ext.append(f"    <closure name=\"boom_cyl_{side}\" frame_a=\"boom_rod_{side}_eye\" frame_b=\"boom_mount_{side}\" axis=\"0 1 0\"/>\n")
        ext.append(f"    <closure name=\"bucket_cyl_{side}\" frame_a=\"bucket_rod_{side}_eye\" frame_b=\"pin_io_{side}\" axis=\"0 1 0\"/>\n")
        ext.append(f"    <closure name=\"i_link_{side}\" frame_a=\"i_link_{side}_end\" frame_b=\"pin_io_{side}\" axis=\"0 1 0\"/>\n")
    for side in ("l", "r"):
        ext.append(f"    <cylinder name=\"boom_cyl_{side}\" joint=\"boom_cyl_{side}_stroke\" function=\"boom\" piston_diameter=\"0.08\" "
                   f"rod_diameter=\"0.04\" piston_seal_inner_diameter=\"0.06\" rod_seal_outer_diameter=\"0.05\" "
                   f"stroke_min=\"{STROKE_BM[0]}\" stroke_max=\"{STROKE_BM[1]}\"/>\n")
    for side in ("l", "r"):
        ext.append(f"    <cylinder name=\"bucket_cyl_{side}\" joint=\"bucket_cyl_{side}_stroke\" function=\"bucket\" piston_diameter=\"0.07\" "
                   f"rod_diameter=\"0.04\" piston_seal_inner_diameter=\"0.06\" rod_seal_outer_diameter=\"0.05\" "
                   f"stroke_min=\"{STROKE_BU[0]}\" stroke_max=\"{STROKE_BU[1]}\"/>\n")
    ext.append("    <imu name=\"S2\" frame=\"imu_s2\" axes=\"ax az gy gz\"/>\n")
    ext.append("    <imu name=\"S3\" frame=\"imu_s3\" axes=\"ax az gy\"/>\n")
    ext.append("    <imu name=\"S4\" frame=\"imu_s4\" axes=\"ax az gy\"/>\n")
    ext.append("    <payload frame=\"payload_point\"/>\n")
    ext.append("    <reduced_model box_height=\"0.3\"/>\n")
    ext.append("    <vehicle wheelbase=\"2.50\" track=\"1.90\" front_axle_x=\"0.30\" axle_z=\"-1.45\" "
               "tyre_stiffness=\"4.0e5\" tyre_damping=\"6.0e3\"/>\n")
    # assembly hints at the reference pose J1 = 0 (boom chord horizontal), mid bucket stroke
    q1 = 0.0
    z2 = 0.5 * (STROKE_BU[0] + STROKE_BU[1])
    beta, io, q2 = bucket_linkage(z2)
    mount_k2 = rot(BM_MOUNT_K3, -q1)
    z1 = float(np.linalg.norm(mount_k2 - BM_BASE_K2))
    cb_dir = elev(mount_k2 - BM_BASE_K2)
    bu_dir = elev(io - BU_BASE_K3)
    kpin_k3 = J2_K3 + rot(KPIN_K4, -q2)
    i_dir = elev(io - kpin_k3) - (-q2)  # in K4
    hints = {"J1": q1, "J2": q2}
    for side in ("l", "r"):
        hints.update({f"boom_cyl_{side}_base": -cb_dir, f"boom_cyl_{side}_stroke": z1,
                      f"bucket_cyl_{side}_base": -bu_dir, f"bucket_cyl_{side}_stroke": z2,
                      f"o_link_{side}_pivot": -beta, f"i_link_{side}_pin": -i_dir})
    out.extend(ext)
    out.append(close_extension(hints))
    return "".join(out)


if __name__ == "__main__":
    target = Path(__file__).resolve().parents[1] / "urdf" / "jd683_nsl.urdf"
    target.write_text(build())
    print(f"wrote {target}")
    print(f"boom chord elevation {math.degrees(boom_elevation(STROKE_BM[0])):.2f} .. "
          f"{math.degrees(boom_elevation(STROKE_BM[1])):.2f} deg; tool carrier vs boom "
          f"{math.degrees(bucket_linkage(STROKE_BU[0])[2]):.2f} .. {math.degrees(bucket_linkage(STROKE_BU[1])[2]):.2f} deg; "
          f"|J1-Opivot| = {U_eff:.4f} m")
