//! What OSM tags (and Copernicus EMS grading fields) say about a building: its damage, its use,
//! its floors, and so how many people it may hold trapped.
//!
//! # Damage
//!
//! No single damage scheme is standard, so every one seen in crisis mapping is read onto one
//! scale, [`Damage`]: `damage=*`, any `damage:*=*` and `*:damage=*` value (the HOT proposal,
//! Ecuador 2016's `damage:evaluation_step:*`, Mayotte 2024's `damage:Chido`, Myanmar 2025's
//! `damage`), `building=damaged|collapsed|ruins`, the lifecycle prefixes `destroyed:building`
//! and `ruins:building`, Copernicus EMS `damage_gra` ("Destroyed", "Damaged", "Possibly
//! damaged", "No visible damage") and the older `grading`, and EMS-98 grades `D1`..`D5`. Meta
//! keys (`damage:event`, dates, sources, reviews) are not grades and are skipped. Where several
//! disagree the worst wins: a crew should look where anyone saw damage.
//!
//! # Occupancy
//!
//! A building's weight is the people it may hold trapped: footprint area x floors x people per
//! square metre of floor for its use x the share of occupants trapped at its damage grade.
//!
//! | use (`building=*`) | m2 of floor per person | why |
//! |---|---|---|
//! | residential, house, apartments, detached, terrace, semidetached_house, dormitory, bungalow | 35 | a dwelling's floor area per resident in European and Japanese housing statistics is 30-40 m2; at night nearly everyone is home |
//! | hotel | 30 | rooms plus staff |
//! | school, kindergarten, college, university | 25 | classrooms hold one pupil per 2-3 m2 for a third of the day; halls, corridors and nights bring the average down |
//! | hospital, clinic | 20 | patients stay day and night, with staff |
//! | office, commercial, public, civic, government | 30 | one worker per 10-15 m2 in working hours, nobody at night |
//! | retail, supermarket, kiosk | 40 | shoppers and staff in opening hours |
//! | church, chapel, cathedral, mosque, temple, synagogue, religious | 100 | full for a few hours a week |
//! | industrial, warehouse, factory, manufacture | 150 | large floors, few workers |
//! | garage, garages, carport, shed, hut, roof, storage_tank, silo, greenhouse, service, transformer_tower, bunker, toilets, barn, cowshed, stable, sty | none | no one lives or works inside |
//! | yes and anything else | 50 | an unknown use, weighted between homes and workplaces |
//!
//! Floors: `building:levels` where tagged; otherwise 3 for apartments, 2 for residential,
//! offices, hotels, schools and hospitals, and 1 for the rest.
//!
//! | damage | share of occupants trapped | why |
//! |---|---|---|
//! | none | 0.002 | falls and light debris trap a few even where nothing is seen from above |
//! | minor (D1-D2, "possibly damaged") | 0.02 | non-structural damage: blocked exits, fallen contents |
//! | major (D3-D4, "damaged") | 0.15 | partial structural failure |
//! | destroyed (D5, collapsed, ruins) | 0.4 | total or near-total collapse traps most of those not killed or out |
//!
//! These shares are assumptions of this project, set by order of magnitude, not calibrated:
//! the prior uses only their ratios, and each ratio says how much more a crew should expect
//! under one grade than another. They are constants here so a review can change them in one
//! place.

use super::osm::tag;

/// One damage scale for every scheme above.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Damage {
    None,
    Minor,
    Major,
    Destroyed,
}

impl Damage {
    /// The share of occupants trapped at this grade (the table above).
    pub fn trapped_share(self) -> f64 {
        match self {
            Damage::None => 0.002,
            Damage::Minor => 0.02,
            Damage::Major => 0.15,
            Damage::Destroyed => 0.4,
        }
    }
}

/// A grade from one value of any scheme, `None` for a value that names no grade.
pub fn grade(value: &str) -> Option<Damage> {
    let v = value.trim().to_ascii_lowercase();
    let v = v.as_str();
    Some(match v {
        "no" | "none" | "no visible damage" | "not affected" | "negligible" | "d0" => Damage::None,
        "minor"
        | "minimal"
        | "slight"
        | "light"
        | "possibly damaged"
        | "possible"
        | "negligible to slight damage"
        | "d1"
        | "d2"
        | "moderate"
        | "moderately damaged" => Damage::Minor,
        "damaged"
        | "yes"
        | "major"
        | "significant"
        | "severe"
        | "heavy"
        | "highly damaged"
        | "substantial"
        | "partial"
        | "partially_collapsed"
        | "d3"
        | "d4" => Damage::Major,
        "destroyed"
        | "complete"
        | "completely destroyed"
        | "collapsed"
        | "ruins"
        | "total"
        | "d5" => Damage::Destroyed,
        _ => return None,
    })
}

/// Keys of the damage schemes that carry no grade (events, dates, sources, reviews).
fn is_meta(key: &str) -> bool {
    let last = key.rsplit(':').next().unwrap_or(key);
    key.contains("source")
        || key.contains("date")
        || key.contains("event")
        || matches!(
            last,
            "reviewed" | "assessement" | "assessment" | "note" | "method" | "type"
        )
}

/// The worst damage the tags name, `None` when they name none (read as undamaged).
pub fn damage_of(tags: &[(String, String)]) -> Option<Damage> {
    let mut worst: Option<Damage> = None;
    let mut see = |d: Option<Damage>| {
        if let Some(d) = d {
            worst = Some(worst.map_or(d, |w| w.max(d)));
        }
    };
    for (k, v) in tags {
        let k = k.as_str();
        match k {
            "building" => see(match v.as_str() {
                "damaged" => Some(Damage::Major),
                "collapsed" | "ruins" => Some(Damage::Destroyed),
                _ => None,
            }),
            "destroyed:building" | "ruins:building" => see(Some(Damage::Destroyed)),
            "damage_gra" | "grading" | "ems98" | "ems-98" => see(grade(v)),
            _ if (k == "damage"
                || k.starts_with("damage:")
                || k.ends_with(":damage")
                || k == "building:damage")
                && !is_meta(k) =>
            {
                see(grade(v));
            }
            _ => {}
        }
    }
    worst
}

/// Whether the tags describe a building (standing, damaged or in ruins) that can hold people.
pub fn is_building(tags: &[(String, String)]) -> bool {
    tags.iter().any(|(k, v)| match k.as_str() {
        "building" => v != "no",
        "destroyed:building" | "ruins:building" => true,
        _ => false,
    })
}

/// The building's use: `building=*`, or the lifecycle prefix's value.
fn use_of(tags: &[(String, String)]) -> &str {
    match tag(tags, "building") {
        Some(v) if !matches!(v, "damaged" | "collapsed" | "ruins" | "no") => v,
        _ => tag(tags, "destroyed:building")
            .or_else(|| tag(tags, "ruins:building"))
            .unwrap_or("yes"),
    }
}

/// Square metres of floor per person for a use (`None`: nobody inside); the table above.
pub fn floor_per_person(use_: &str) -> Option<f64> {
    Some(match use_ {
        "residential" | "house" | "apartments" | "detached" | "terrace" | "semidetached_house"
        | "dormitory" | "bungalow" => 35.0,
        "hotel" => 30.0,
        "school" | "kindergarten" | "college" | "university" => 25.0,
        "hospital" | "clinic" => 20.0,
        "office" | "commercial" | "public" | "civic" | "government" => 30.0,
        "retail" | "supermarket" | "kiosk" => 40.0,
        "church" | "chapel" | "cathedral" | "mosque" | "temple" | "synagogue" | "religious" => {
            100.0
        }
        "industrial" | "warehouse" | "factory" | "manufacture" => 150.0,
        "garage" | "garages" | "carport" | "shed" | "hut" | "roof" | "storage_tank" | "silo"
        | "greenhouse" | "service" | "transformer_tower" | "bunker" | "toilets" | "barn"
        | "cowshed" | "stable" | "sty" => return None,
        _ => 50.0,
    })
}

/// Floors: `building:levels` where tagged (at least 1, at most 200), else by use.
pub fn levels_of(tags: &[(String, String)]) -> f64 {
    let tagged = tag(tags, "building:levels")
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|v| v.is_finite());
    if let Some(l) = tagged {
        return l.clamp(1.0, 200.0);
    }
    match use_of(tags) {
        "apartments" => 3.0,
        "residential" | "office" | "hotel" | "school" | "hospital" => 2.0,
        _ => 1.0,
    }
}

/// Expected people trapped in a building of `area_m2` footprint with these tags.
pub fn trapped(tags: &[(String, String)], area_m2: f64) -> f64 {
    let Some(per_person) = floor_per_person(use_of(tags)) else {
        return 0.0;
    };
    let damage = damage_of(tags).unwrap_or(Damage::None);
    area_m2.max(0.0) * levels_of(tags) / per_person * damage.trapped_share()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
        pairs
            .iter()
            .map(|&(k, v)| (k.to_owned(), v.to_owned()))
            .collect()
    }

    #[test]
    fn every_scheme_reads_onto_one_scale_and_the_worst_wins() {
        assert_eq!(damage_of(&t(&[("building", "yes")])), None);
        assert_eq!(
            damage_of(&t(&[("building", "collapsed")])),
            Some(Damage::Destroyed)
        );
        assert_eq!(
            damage_of(&t(&[("building", "house"), ("damage", "destroyed")])),
            Some(Damage::Destroyed)
        );
        assert_eq!(
            damage_of(&t(&[("damage:Chido", "significant")])),
            Some(Damage::Major)
        );
        assert_eq!(
            damage_of(&t(&[("damage:evaluation_step:imagery", "damaged")])),
            Some(Damage::Major)
        );
        assert_eq!(
            damage_of(&t(&[("damage_gra", "Possibly damaged")])),
            Some(Damage::Minor)
        );
        assert_eq!(damage_of(&t(&[("grading", "D5")])), Some(Damage::Destroyed));
        assert_eq!(
            damage_of(&t(&[("destroyed:building", "yes")])),
            Some(Damage::Destroyed)
        );
        // Meta keys name no grade, however their values read.
        assert_eq!(
            damage_of(&t(&[("damage:event", "destroyed"), ("source:damage", "x")])),
            None
        );
        assert_eq!(
            damage_of(&t(&[("damage", "minor"), ("typhoon:damage", "destroyed")])),
            Some(Damage::Destroyed)
        );
    }

    #[test]
    fn occupancy_follows_area_floors_use_and_damage() {
        let home = t(&[("building", "house")]);
        let flats = t(&[("building", "apartments"), ("building:levels", "6")]);
        let shed = t(&[("building", "shed"), ("damage", "destroyed")]);
        let ruin = t(&[("building", "residential"), ("damage", "destroyed")]);
        assert!((trapped(&home, 100.0) - 100.0 / 35.0 * 0.002).abs() < 1e-12);
        assert!((trapped(&flats, 100.0) - 600.0 / 35.0 * 0.002).abs() < 1e-12);
        assert_eq!(trapped(&shed, 100.0), 0.0);
        // A collapsed home weighs 200 times an intact one of the same size and floors.
        let intact = t(&[("building", "residential")]);
        assert!((trapped(&ruin, 80.0) / trapped(&intact, 80.0) - 200.0).abs() < 1e-9);
        assert!(is_building(&t(&[("ruins:building", "yes")])));
        assert!(!is_building(&t(&[("building", "no")])));
        assert_eq!(levels_of(&t(&[("building:levels", "nan")])), 1.0);
    }
}
