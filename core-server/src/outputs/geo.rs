//! The grid on the globe as the outputs use it: the shared frame
//! ([`xface_protocol::geo`], the same one an agent maps GPS fixes with) and MGRS references.
//!
//! MGRS references (`geoconvert`) are given at 1 m precision (10 digits) for the cell centre;
//! a cell of 20 m spans about 20 units in the last digits. They live here, not in the frame,
//! so that the agent binary links no MGRS code.

use geoconvert::LatLon;
use xface_protocol::picture::grid::Cell;

pub use xface_protocol::geo::{GeoFrame, LatLonDeg};

/// MGRS references of cells.
pub trait CellMgrs {
    /// The MGRS reference of a cell's centre at 1 m precision (`18TWL8566411131`); `None`
    /// only for a point MGRS cannot name (never for a valid origin and a grid under 1000 km).
    fn mgrs(&self, cell: Cell) -> Option<String>;
}

impl CellMgrs for GeoFrame {
    fn mgrs(&self, cell: Cell) -> Option<String> {
        let p = self.cell_centre(cell);
        LatLon::create(p.lat, p.lon)
            .ok()
            .map(|ll| ll.to_mgrs(5).to_string())
    }
}

#[cfg(test)]
mod tests {
    use xface_protocol::picture::grid::Dims;
    use xface_protocol::scenario::Geo;

    use super::*;

    #[test]
    fn mgrs_names_the_cell() {
        let f = GeoFrame::new(
            &Geo {
                origin: [38.2682, 140.8694],
                rotation_deg: 30.0,
            },
            20.0,
            Dims::new(10, 10),
        );
        let m = f.mgrs(Cell::new(0, 0)).unwrap();
        // Sendai lies in UTM zone 54, band S.
        assert!(m.starts_with("54S"), "{m}");
        assert_eq!(m.len(), 15, "{m}");
        assert_ne!(m, f.mgrs(Cell::new(1, 0)).unwrap());
    }
}
