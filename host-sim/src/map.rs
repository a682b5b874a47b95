//! ARIA map files (`.map`, "2D-Map", as Mapper3 and MobileSim read them; docs/mobilesim.md):
//! the LINES are walls, the DATA points are obstacles, the first `RobotHome` (else the
//! first `Dock`) is where a robot starts. Other header lines and map objects are read
//! past: they mean something to navigation, nothing to the physics.

use std::fmt;

/// A map as the simulation uses it. Millimetres in the file; metres here.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Map {
    /// Wall segments, each with the file line it came from: (from, to, line).
    pub lines: Vec<([f64; 2], [f64; 2], usize)>,
    /// Point obstacles, each with its file line.
    pub points: Vec<([f64; 2], usize)>,
    /// The start pose (x m, y m, heading degrees): the first `RobotHome`, else the first
    /// `Dock`.
    pub home: Option<[f64; 3]>,
    /// The points' grid resolution, m (`Resolution:`, 20 mm when absent): the size of a
    /// point obstacle.
    pub resolution_m: f64,
}

/// What is wrong with a map file, and where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MapError {
    /// The file.
    pub file: String,
    /// The line, from 1; `None` when the file could not be read at all.
    pub line: Option<usize>,
    /// What is wrong and what was expected.
    pub message: String,
}

impl fmt::Display for MapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(line) => write!(f, "{}:{line}: {}", self.file, self.message),
            None => write!(f, "{}: {}", self.file, self.message),
        }
    }
}

impl std::error::Error for MapError {}

/// The intro lines ARIA accepts.
const INTROS: [&str; 5] = [
    "2D-Map",
    "2D-Map-Ex",
    "2D-Map-Ex2",
    "2D-Map-Ex3",
    "2D-Map-Ex4",
];

/// The largest map file read (a building's scan with a million points is about 12 MB).
const MAX_BYTES: u64 = 256 << 20;

/// Coordinates farther out than this (mm) are refused: no building is 10 km across.
const MAX_MM: f64 = 1e7;

#[derive(Clone, Copy, PartialEq)]
enum Section {
    Header,
    Lines,
    Points,
    /// A data section of another sensor (`-Ex` maps): read past.
    Other,
}

impl Map {
    /// Read a map file.
    pub fn load(path: &std::path::Path) -> Result<Map, MapError> {
        use std::io::Read;
        let file = path.display().to_string();
        let cannot = |e: std::io::Error| MapError {
            file: file.clone(),
            line: None,
            message: format!("cannot read the map: {e}"),
        };
        // (Read through a limit: a path to a device or a huge file is refused, not read
        // for ever.)
        let mut text = String::new();
        std::fs::File::open(path)
            .and_then(|f| f.take(MAX_BYTES + 1).read_to_string(&mut text))
            .map_err(cannot)?;
        if text.len() as u64 > MAX_BYTES {
            return Err(MapError {
                file,
                line: None,
                message: format!("larger than {} MB: not a map", MAX_BYTES >> 20),
            });
        }
        Map::parse(&text, &file)
    }

    /// Parse a map's text (`file` names it in errors).
    pub fn parse(text: &str, file: &str) -> Result<Map, MapError> {
        let err = |line: usize, message: String| MapError {
            file: file.to_string(),
            line: Some(line),
            message,
        };
        let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim()));
        let intro = lines.by_ref().find(|(_, l)| !l.is_empty());
        match intro {
            Some((_, l)) if INTROS.contains(&l) => {}
            Some((n, l)) => {
                return Err(err(
                    n,
                    format!(
                        "not an ARIA map: the first line is `{l}`, expected `2D-Map` (or 2D-Map-Ex…)"
                    ),
                ));
            }
            None => return Err(err(1, "empty file: expected `2D-Map`".into())),
        }
        let mut map = Map {
            resolution_m: 0.02,
            ..Map::default()
        };
        let mut dock = None;
        let mut section = Section::Header;
        for (n, l) in lines {
            if l.is_empty() {
                continue;
            }
            // A data tag: a line of one word with no colon.
            if !l.contains(':') && !l.contains(' ') && l.chars().any(|c| c.is_ascii_alphabetic()) {
                section = match l {
                    "LINES" => Section::Lines,
                    "DATA" => Section::Points,
                    _ => Section::Other,
                };
                continue;
            }
            match section {
                Section::Lines => {
                    let v = numbers::<4>(l).map_err(|m| err(n, format!("a LINES entry {m}")))?;
                    map.lines.push((
                        [v[0] / 1000.0, v[1] / 1000.0],
                        [v[2] / 1000.0, v[3] / 1000.0],
                        n,
                    ));
                }
                Section::Points => {
                    let v = numbers::<2>(l).map_err(|m| err(n, format!("a DATA entry {m}")))?;
                    map.points.push(([v[0] / 1000.0, v[1] / 1000.0], n));
                }
                Section::Other => {}
                Section::Header => {
                    let Some((key, rest)) = l.split_once(':') else {
                        return Err(err(
                            n,
                            format!("`{l}` is neither `Key: values` nor a data tag (LINES, DATA)"),
                        ));
                    };
                    match key {
                        "Resolution" => {
                            let v = numbers::<1>(rest)
                                .map_err(|m| err(n, format!("Resolution: {m}")))?;
                            if v[0] <= 0.0 {
                                return Err(err(
                                    n,
                                    format!("Resolution: must be above 0 mm (is {})", v[0]),
                                ));
                            }
                            map.resolution_m = v[0] / 1000.0;
                        }
                        "Cairn" => {
                            let mut words = rest.split_whitespace();
                            let ty = words.next().unwrap_or("");
                            let is_home = ty.eq_ignore_ascii_case("RobotHome");
                            let is_dock = ty.eq_ignore_ascii_case("Dock");
                            if is_home || is_dock {
                                let pose: Vec<&str> = words.take(3).collect();
                                let v = numbers::<3>(&pose.join(" ")).map_err(|m| {
                                    err(
                                        n,
                                        format!("Cairn: {ty}: the pose (x mm, y mm, degrees) {m}"),
                                    )
                                })?;
                                let pose = [v[0] / 1000.0, v[1] / 1000.0, v[2]];
                                if is_home && map.home.is_none() {
                                    map.home = Some(pose);
                                } else if is_dock && dock.is_none() {
                                    dock = Some(pose);
                                }
                            }
                        }
                        _ => {}
                    }
                }
            }
        }
        map.home = map.home.or(dock);
        Ok(map)
    }

    /// The world's extent: lowest and highest corners over lines and points (m), if any.
    pub fn bounds(&self) -> Option<([f64; 2], [f64; 2])> {
        let pts = self
            .lines
            .iter()
            .flat_map(|(a, b, _)| [*a, *b])
            .chain(self.points.iter().map(|(p, _)| *p));
        pts.fold(None, |acc, p| {
            Some(match acc {
                None => (p, p),
                Some((lo, hi)) => (
                    [f64::min(lo[0], p[0]), f64::min(lo[1], p[1])],
                    [f64::max(hi[0], p[0]), f64::max(hi[1], p[1])],
                ),
            })
        })
    }
}

/// Exactly `N` finite numbers, separated by white space, within [`MAX_MM`].
fn numbers<const N: usize>(s: &str) -> Result<[f64; N], String> {
    let mut out = [0.0; N];
    let mut words = s.split_whitespace();
    for (k, slot) in out.iter_mut().enumerate() {
        let Some(w) = words.next() else {
            return Err(format!("has {k} numbers, expected {N}: `{}`", s.trim()));
        };
        let v: f64 = w
            .parse()
            .map_err(|_| format!("has `{w}` where a number was expected: `{}`", s.trim()))?;
        if !v.is_finite() || v.abs() > MAX_MM {
            return Err(format!("has {w}, beyond {MAX_MM} mm"));
        }
        *slot = v;
    }
    if let Some(w) = words.next() {
        return Err(format!("has `{w}` after {N} numbers: `{}`", s.trim()));
    }
    Ok(out)
}

#[cfg(test)]
mod test {
    use super::*;

    /// The shipped sample: two rooms joined by a 1.2 m door, a pillar, four points, the
    /// home; the goal and the forbidden line are not walls.
    #[test]
    fn the_sample_map_reads_as_aria_reads_it() {
        let m = Map::parse(include_str!("../maps/lab.map"), "lab.map").unwrap();
        assert_eq!(m.lines.len(), 10);
        assert_eq!(m.points.len(), 4);
        assert_eq!(m.home, Some([1.5, 3.0, 90.0]));
        assert_eq!(m.resolution_m, 0.02);
        assert_eq!(
            (m.lines[0].0, m.lines[0].1, m.lines[0].2),
            ([0.0, 0.0], [10.0, 0.0], 15)
        );
        assert_eq!(m.bounds(), Some(([0.0, 0.0], [10.0, 6.0])));
    }

    #[test]
    fn bad_maps_say_what_and_where() {
        for (text, want) in [
            ("", "map.map:1: empty file"),
            ("Hello\n", "map.map:1: not an ARIA map"),
            (
                "2D-Map\nLINES\n0 0 1000\n",
                "map.map:3: a LINES entry has 3 numbers, expected 4",
            ),
            (
                "2D-Map\nDATA\n0 x\n",
                "map.map:3: a DATA entry has `x` where a number",
            ),
            (
                "2D-Map\nDATA\n1 2 3\n",
                "map.map:3: a DATA entry has `3` after 2 numbers",
            ),
            (
                "2D-Map\nResolution: 0\n",
                "map.map:2: Resolution: must be above 0",
            ),
            (
                "2D-Map\nCairn: RobotHome 1 two 3 \"\" ICON \"h\"\n",
                "map.map:2: Cairn: RobotHome: the pose",
            ),
            (
                "2D-Map\nnonsense here\n",
                "map.map:2: `nonsense here` is neither",
            ),
            (
                "2D-Map\nLINES\n0 0 1e9 0\n",
                "map.map:3: a LINES entry has 1e9, beyond",
            ),
        ] {
            let e = Map::parse(text, "map.map").unwrap_err().to_string();
            assert!(e.starts_with(want), "{text:?}: {e}");
        }
    }

    /// A points-only map keeps its points (MobileSim drops them: a bug not followed);
    /// a Dock is the start without a RobotHome; another sensor's section is read past.
    #[test]
    fn points_only_dock_start_and_other_sections() {
        let text = "2D-Map-Ex\nCairn: Dock 500 -250 180 \"\" ICON \"d\"\nDATA\n10 20\nLASER_DATA\n1 2 3 4 5\n";
        let m = Map::parse(text, "m").unwrap();
        assert_eq!(m.points.len(), 1);
        assert!(m.lines.is_empty());
        assert_eq!(m.home, Some([0.5, -0.25, 180.0]));
    }
}
