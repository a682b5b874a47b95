#!/usr/bin/env python3
"""Writes host-sim/scenarios/bench/*.toml, the fixed geometry of `host-sim bench`'s
families (the rooms come from `gen room`, the paper family is the shipped scenarios).
Run from the repository root; the files are committed, so this only documents and
remakes them."""
import math, os

OUT = "host-sim/scenarios/bench"
VMAX = 0.4


def limit(robots):
    ideal = max(math.hypot(r["goal"][0] - r["start"][0], r["goal"][1] - r["start"][1]) for r in robots) / VMAX
    return round(3 * ideal + 30)


def fmt(v):
    t = f"{float(v):.4f}".rstrip("0")
    return t + "0" if t.endswith(".") else t


def write(name, desc, robots, obstacles=(), radio_range=10.0):
    lines = [f"# {desc}", "# (written by scripts/bench-scenarios.py)", f'name = "{name}"',
             f'description = "{desc}"', f"time_limit_s = {limit(robots)}", ""]
    for r in robots:
        s, g = r["start"], r["goal"]
        lines += ["[[robots]]", f"id = {r['id']}", f'model = "{r.get("model", "p3dx-sh")}"',
                  f"start = [{fmt(s[0])}, {fmt(s[1])}, {fmt(s[2])}]", f"goal = [{fmt(g[0])}, {fmt(g[1])}]", ""]
    for o in obstacles:
        lines += ["[[obstacles]]", 'type = "wall"', f"from = [{fmt(o[0][0])}, {fmt(o[0][1])}]",
                  f"to = [{fmt(o[1][0])}, {fmt(o[1][1])}]", ""]
    lines += ["[radio]", f"range_m = {fmt(radio_range)}", ""]
    with open(os.path.join(OUT, name + ".toml"), "w") as f:
        f.write("\n".join(lines))


def box(x0, y0, x1, y1):
    """The four walls of a rectangle."""
    return [((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))]


def robot(i, x, y, deg, gx, gy, model="p3dx-sh"):
    return {"id": i, "start": [x, y, deg], "goal": [gx, gy], "model": model}


# swap: N P3-DX on a ring of radius max(3, N/4) m, each to the antipode; exactly symmetric.
for n in [2, 4, 8, 16, 32, 64, 128]:
    r = max(3.0, n / 4)
    rs = []
    for i in range(n):
        a = 2 * math.pi * i / n
        x, y = r * math.cos(a), r * math.sin(a)
        x, y = (0.0 if abs(x) < 1e-9 else x), (0.0 if abs(y) < 1e-9 else y)
        rs.append(robot(i + 1, x, y, (math.degrees(a) + 180) % 360, -x, -y))
    write(f"swap-{n}", f"{n} P3-DX robots swap across a ring of radius {fmt(r)} m", rs)

# cross: two columns of 4 crossing at right angles; every second robot a P3-AT.
rs = []
for k, o in enumerate([-1.2, -0.4, 0.4, 1.2]):
    m = "p3at-sh" if k % 2 else "p3dx-sh"
    rs.append(robot(k + 1, -4.0, o, 0, 4.0, o, m))
    rs.append(robot(k + 5, o, -4.0, 90, o, 4.0, "p3dx-sh" if k % 2 else "p3at-sh"))
write("cross", "two groups of 4 (P3-DX and P3-AT) cross at right angles", sorted(rs, key=lambda r: r["id"]))

# door: a wall along x = 0 with a doorway of width W at y = 0; robots swap sides.
for w in [1.0, 1.5]:
    # The wall spans a closed 10 m room: the doorway is the only way across.
    walls = [((0, -5), (0, -w / 2)), ((0, w / 2), (0, 5))] + box(-5, -5, 5, 5)
    write(f"door-{w:.1f}-2", f"two P3-DX swap through a {w} m doorway in a wall across a closed room",
          [robot(1, -3, 0, 0, 3, 0), robot(2, 3, 0, 180, -3, 0)], walls)
    at = "p3at-sh" if w >= 1.5 else "p3dx-sh"
    write(f"door-{w:.1f}-4", f"four robots swap through a {w} m doorway in a wall across a closed room",
          [robot(1, -3, 0.8, 0, 3, 0.8), robot(2, -3, -0.8, 0, 3, -0.8, at),
           robot(3, 3, 0.8, 180, -3, 0.8, at), robot(4, 3, -0.8, 180, -3, -0.8)], walls)

# corridor: 1.5 m wide, 8 m long; two robots enter from each end (one P3-AT each side).
# Two blocks meet the outer walls above and below it: the corridor is the only way across.
walls = [((-4, -0.75), (4, -0.75)), ((-4, 0.75), (4, 0.75)),
         ((-4, 0.75), (-4, 3)), ((-4, -0.75), (-4, -3)), ((4, 0.75), (4, 3)), ((4, -0.75), (4, -3))] \
    + box(-8, -3, 8, 3)
write("corridor", "a 1.5 m x 8 m corridor between walls, two robots entering from each end",
      [robot(1, -5.2, 0, 0, 6.6, 0), robot(2, -6.6, 0, 0, 5.2, 0, "p3at-sh"),
       robot(3, 5.2, 0, 180, -6.6, 0), robot(4, 6.6, 0, 180, -5.2, 0, "p3at-sh")], walls)

# trap: a U-shaped cul-de-sac opening toward the robot, between start and goal; and an L.
write("trap-u", "a U-shaped cul-de-sac (2 m wide, 1.5 m deep) between start and goal",
      [robot(1, -3, 0, 0, 3, 0)],
      [((-0.5, 1), (1, 1)), ((1, 1), (1, -1)), ((1, -1), (-0.5, -1))])
write("trap-l", "an L-shaped corner between start and goal, its inside toward the robot",
      [robot(1, -3, 0.5, 0, 3, 0.5, "p3at-sh")],
      [((0, -1.5), (0, 2)), ((0, 2), (-1.5, 2))])
