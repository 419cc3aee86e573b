//! The grid on the globe: cells to WGS84 and back.
//!
//! Here, not in the core, because both ends map positions: the core's outputs place cells on
//! the globe, and an agent reading GPS (`xface-agent --gpsd`) turns a fix into its cell. One
//! frame on both sides means a position reported is the cell shown. MGRS references are the
//! core's (`xface_core::outputs::geo`), so the agent links no MGRS code.
//!
//! The grid is a plane laid on the Earth at `[geo].origin` (the centre of cell `(0, 0)`), its
//! +x axis pointing east and +y south before `rotation_deg` turns it clockwise. A grid point
//! is placed by the geodesic from the origin with the point's planar bearing and distance (an
//! azimuthal equidistant projection centred on the origin), on the WGS84 ellipsoid
//! (`geographiclib-rs`, Karney's algorithms, accurate to nanometres). So distances and
//! bearings from the origin are exact, and `to_grid` inverts `point` to within 1e-9 cells.
//!
//! # Error bounds
//!
//! Any plane laid on a curved Earth is distorted away from its centre. For the azimuthal
//! equidistant projection the scale error across the grid grows as `(d / R)^2 / 6`, d the
//! distance from the origin and R about 6371 km: a 35x35 grid of 20 m cells (d at most 990 m)
//! is off by under 0.01 mm across its far corner, a 100x100 grid of 50 m cells (d at most
//! 7.1 km) by under 0.01 m. Both are far below a cell, and below GPS error (metres); the
//! tests check a round trip over every cell and the far corner's distance.

use crate::picture::grid::{Cell, Dims};
use crate::scenario::Geo;
use geographiclib_rs::{DirectGeodesic, Geodesic, InverseGeodesic};

/// A point in WGS84 degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LatLonDeg {
    pub lat: f64,
    pub lon: f64,
}

/// Where the grid lies on Earth.
#[derive(Clone, Debug)]
pub struct GeoFrame {
    origin: LatLonDeg,
    rotation_deg: f64,
    cell_m: f64,
    dims: Dims,
    geod: Geodesic,
}

impl GeoFrame {
    /// The frame of a scenario's `[geo]`, cell size and grid.
    pub fn new(geo: &Geo, cell_m: f64, dims: Dims) -> Self {
        Self {
            origin: LatLonDeg {
                lat: geo.origin[0],
                lon: geo.origin[1],
            },
            rotation_deg: geo.rotation_deg,
            cell_m,
            dims,
            geod: Geodesic::wgs84(),
        }
    }

    pub fn dims(&self) -> Dims {
        self.dims
    }

    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    pub fn origin(&self) -> LatLonDeg {
        self.origin
    }

    pub fn rotation_deg(&self) -> f64 {
        self.rotation_deg
    }

    /// Grid coordinates (in cells; cell centres at integers) to metres east and north of the
    /// origin, after the rotation.
    fn to_east_north(&self, x: f64, y: f64) -> (f64, f64) {
        let (e, n) = (x * self.cell_m, -y * self.cell_m);
        let (s, c) = self.rotation_deg.to_radians().sin_cos();
        // Clockwise by the rotation, seen from above with north up.
        (e * c + n * s, -e * s + n * c)
    }

    fn east_north_to_grid(&self, e: f64, n: f64) -> (f64, f64) {
        let (s, c) = self.rotation_deg.to_radians().sin_cos();
        let (e0, n0) = (e * c - n * s, e * s + n * c);
        (e0 / self.cell_m, -n0 / self.cell_m)
    }

    /// A point in grid coordinates (fractional cells) on the globe.
    pub fn point(&self, x: f64, y: f64) -> LatLonDeg {
        let (e, n) = self.to_east_north(x, y);
        let dist = e.hypot(n);
        if dist == 0.0 {
            return self.origin;
        }
        let azimuth = e.atan2(n).to_degrees();
        let (lat, lon) = self
            .geod
            .direct(self.origin.lat, self.origin.lon, azimuth, dist);
        LatLonDeg {
            lat,
            lon: normalise_lon(lon),
        }
    }

    /// The centre of a cell.
    pub fn cell_centre(&self, cell: Cell) -> LatLonDeg {
        self.point(f64::from(cell.x), f64::from(cell.y))
    }

    /// A cell's four corners, counter-clockwise as seen from above (RFC 7946's outer-ring
    /// order), starting at the north-west corner of the unrotated grid.
    pub fn cell_corners(&self, cell: Cell) -> [LatLonDeg; 4] {
        let (x, y) = (f64::from(cell.x), f64::from(cell.y));
        // +y is south: (x-.5, y-.5) is north-west; going to (x-.5, y+.5) heads south, so
        // NW -> SW -> SE -> NE turns counter-clockwise.
        [
            self.point(x - 0.5, y - 0.5),
            self.point(x - 0.5, y + 0.5),
            self.point(x + 0.5, y + 0.5),
            self.point(x + 0.5, y - 0.5),
        ]
    }

    /// A WGS84 point to grid coordinates (fractional cells).
    pub fn to_grid(&self, p: LatLonDeg) -> (f64, f64) {
        let (dist, azimuth, _, _): (f64, f64, f64, f64) =
            self.geod
                .inverse(self.origin.lat, self.origin.lon, p.lat, p.lon);
        let az = azimuth.to_radians();
        self.east_north_to_grid(dist * az.sin(), dist * az.cos())
    }

    /// The true bearing (degrees clockwise from north, in `[0, 360)`) and the geodesic distance
    /// (metres) from one point to another: what guidance to a target tells a person.
    pub fn bearing_distance(&self, from: LatLonDeg, to: LatLonDeg) -> (f64, f64) {
        let (dist, azimuth, _, _): (f64, f64, f64, f64) =
            self.geod.inverse(from.lat, from.lon, to.lat, to.lon);
        (azimuth.rem_euclid(360.0), dist)
    }

    /// The grid cell holding a WGS84 point, if it is on the grid.
    pub fn cell_at(&self, p: LatLonDeg) -> Option<Cell> {
        let (x, y) = self.to_grid(p);
        // `NaN as i32` is 0: a point that is no point must not land on cell (0, 0).
        if !(x.is_finite() && y.is_finite()) {
            return None;
        }
        self.dims.checked(x.round() as i32, y.round() as i32)
    }
}

fn normalise_lon(lon: f64) -> f64 {
    let l = (lon + 180.0).rem_euclid(360.0) - 180.0;
    if l == -180.0 && lon > 0.0 { 180.0 } else { l }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(rotation_deg: f64, cell_m: f64, w: u16) -> GeoFrame {
        GeoFrame::new(
            &Geo {
                origin: [38.2682, 140.8694],
                rotation_deg,
            },
            cell_m,
            Dims::new(w, w),
        )
    }

    #[test]
    fn origin_cell_is_the_origin_and_axes_point_as_documented() {
        let f = frame(0.0, 20.0, 35);
        assert_eq!(f.cell_centre(Cell::new(0, 0)), f.origin());
        let east = f.cell_centre(Cell::new(1, 0));
        let south = f.cell_centre(Cell::new(0, 1));
        assert!(east.lon > f.origin().lon && (east.lat - f.origin().lat).abs() < 1e-7);
        assert!(south.lat < f.origin().lat && (south.lon - f.origin().lon).abs() < 1e-9);
        // 20 m of latitude is about 0.00018 degrees.
        assert!((f.origin().lat - south.lat - 20.0 / 111_000.0).abs() < 2e-6);
        // Turned 90 degrees clockwise, +x points south.
        let turned = frame(90.0, 20.0, 35).cell_centre(Cell::new(1, 0));
        assert!(turned.lat < f.origin().lat && (turned.lon - f.origin().lon).abs() < 1e-9);
    }

    #[test]
    fn every_cell_round_trips_and_the_far_corner_is_where_the_plane_says() {
        for rot in [0.0, 12.5, -135.0] {
            let f = frame(rot, 20.0, 35);
            for y in 0..35 {
                for x in 0..35 {
                    let c = Cell::new(x, y);
                    let p = f.cell_centre(c);
                    let (gx, gy) = f.to_grid(p);
                    assert!((gx - f64::from(x)).abs() < 1e-9 && (gy - f64::from(y)).abs() < 1e-9);
                    assert_eq!(f.cell_at(p), Some(c));
                }
            }
            let far = f.cell_centre(Cell::new(34, 34));
            let o = f.origin();
            let d: f64 = Geodesic::wgs84().inverse(o.lat, o.lon, far.lat, far.lon);
            assert!((d - 34.0 * 20.0 * 2f64.sqrt()).abs() < 1e-6, "{d}");
        }
        assert_eq!(
            frame(0.0, 20.0, 35).cell_at(LatLonDeg { lat: 0.0, lon: 0.0 }),
            None
        );
        let nan = LatLonDeg {
            lat: f64::NAN,
            lon: 140.8694,
        };
        assert_eq!(frame(0.0, 20.0, 35).cell_at(nan), None);
    }

    #[test]
    fn bearing_and_distance_point_along_the_grid() {
        let f = frame(0.0, 20.0, 35);
        let o = f.cell_centre(Cell::new(0, 0));
        let (east_deg, east_m) = f.bearing_distance(o, f.cell_centre(Cell::new(3, 0)));
        assert!((east_deg - 90.0).abs() < 0.01 && (east_m - 60.0).abs() < 1e-6);
        let (north_deg, north_m) = f.bearing_distance(f.cell_centre(Cell::new(0, 2)), o);
        assert!((north_deg.min(360.0 - north_deg)).abs() < 1e-6 && (north_m - 40.0).abs() < 1e-6);
        let (west_deg, _) = f.bearing_distance(f.cell_centre(Cell::new(3, 0)), o);
        assert!((west_deg - 270.0).abs() < 0.01, "{west_deg}");
    }

    #[test]
    fn corners_are_counter_clockwise() {
        let f = frame(30.0, 20.0, 10);
        let ring = f.cell_corners(Cell::new(3, 4));
        // Shoelace on (lon, lat): positive area = counter-clockwise.
        let area: f64 = (0..4)
            .map(|i| {
                let (a, b) = (ring[i], ring[(i + 1) % 4]);
                a.lon * b.lat - b.lon * a.lat
            })
            .sum();
        assert!(area > 0.0);
    }

    #[test]
    fn longitudes_stay_in_range_across_the_antimeridian() {
        let f = GeoFrame::new(
            &Geo {
                origin: [0.0, 179.9999],
                rotation_deg: 0.0,
            },
            20.0,
            Dims::new(10, 10),
        );
        let p = f.cell_centre(Cell::new(9, 0));
        assert!((-180.0..=180.0).contains(&p.lon) && p.lon < 0.0, "{p:?}");
        assert_eq!(f.cell_at(p), Some(Cell::new(9, 0)));
    }
}
