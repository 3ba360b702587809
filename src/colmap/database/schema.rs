//! The COLMAP 3.8 schema tiepoint creates, and what it finds in a database it opens.
//!
//! Creation: the statements below are, byte for byte, the `sql` that COLMAP 3.8's
//! `database_creator` leaves in `sqlite_master` (same tables, columns, constraints,
//! index, in the same order), and the database gets COLMAP 3.8's `user_version`
//! (3800) and WAL journal mode. A test compares `sqlite_master` with the binary's.
//!
//! Opening: the schema generation is read from the tables and columns present, never
//! changed (no `ALTER TABLE`, no `user_version` update, unlike COLMAP, which migrates
//! every database it opens):
//! - 3.8/3.9: the six tables, image priors as `prior_q*`/`prior_t*` columns of `images`;
//! - 3.10/3.11: a `pose_priors` table, `images` without prior columns;
//! - 3.12/3.13: `rigs`, `rig_sensors`, `frames`, `frame_data`;
//! - 4.x: a `descriptors.type` column (the feature extractor type, SIFT = 0).
//!
//! Writes name only columns the opened table has; a column tiepoint does not know that
//! is `NOT NULL` without a default blocks inserts into its table with a typed error.
use rusqlite::Connection;

use super::error::{Ctx, DatabaseError};

/// `PRAGMA user_version` COLMAP 3.8 writes (its `COLMAP_VERSION_NUMBER`).
pub const COLMAP_3_8_USER_VERSION: i64 = 3800;

pub(crate) const CREATE_CAMERAS: &str = concat!(
    "CREATE TABLE cameras   (camera_id            INTEGER  PRIMARY KEY AUTOINCREMENT  NOT NULL,",
    "    model                INTEGER                             NOT NULL,",
    "    width                INTEGER                             NOT NULL,",
    "    height               INTEGER                             NOT NULL,",
    "    params               BLOB,",
    "    prior_focal_length   INTEGER                             NOT NULL)",
);
pub(crate) const CREATE_IMAGES: &str = concat!(
    "CREATE TABLE images   (image_id   INTEGER  PRIMARY KEY AUTOINCREMENT  NOT NULL,",
    "    name       TEXT                                NOT NULL UNIQUE,",
    "    camera_id  INTEGER                             NOT NULL,",
    "    prior_qw   REAL,",
    "    prior_qx   REAL,",
    "    prior_qy   REAL,",
    "    prior_qz   REAL,",
    "    prior_tx   REAL,",
    "    prior_ty   REAL,",
    "    prior_tz   REAL,",
    "CONSTRAINT image_id_check CHECK(image_id >= 0 and image_id < 2147483647),",
    "FOREIGN KEY(camera_id) REFERENCES cameras(camera_id))",
);
pub(crate) const CREATE_INDEX_NAME: &str = "CREATE UNIQUE INDEX index_name ON images(name)";
pub(crate) const CREATE_KEYPOINTS: &str = concat!(
    "CREATE TABLE keypoints   (image_id  INTEGER  PRIMARY KEY  NOT NULL,",
    "    rows      INTEGER               NOT NULL,",
    "    cols      INTEGER               NOT NULL,",
    "    data      BLOB,",
    "FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE)",
);
pub(crate) const CREATE_DESCRIPTORS: &str = concat!(
    "CREATE TABLE descriptors   (image_id  INTEGER  PRIMARY KEY  NOT NULL,",
    "    rows      INTEGER               NOT NULL,",
    "    cols      INTEGER               NOT NULL,",
    "    data      BLOB,",
    "FOREIGN KEY(image_id) REFERENCES images(image_id) ON DELETE CASCADE)",
);
pub(crate) const CREATE_MATCHES: &str = concat!(
    "CREATE TABLE matches   (pair_id  INTEGER  PRIMARY KEY  NOT NULL,",
    "    rows     INTEGER               NOT NULL,",
    "    cols     INTEGER               NOT NULL,",
    "    data     BLOB)",
);
pub(crate) const CREATE_TWO_VIEW_GEOMETRIES: &str = concat!(
    "CREATE TABLE two_view_geometries   (pair_id  INTEGER  PRIMARY KEY  NOT NULL,",
    "    rows     INTEGER               NOT NULL,",
    "    cols     INTEGER               NOT NULL,",
    "    data     BLOB,",
    "    config   INTEGER               NOT NULL,",
    "    F        BLOB,",
    "    E        BLOB,",
    "    H        BLOB,",
    "    qvec     BLOB,",
    "    tvec     BLOB)",
);

/// The creation statements in COLMAP 3.8's order (`sqlite_sequence` appears by itself
/// after the first AUTOINCREMENT table, as it does for COLMAP).
pub(crate) const CREATE_3_8: [&str; 7] = [
    CREATE_CAMERAS,
    CREATE_IMAGES,
    CREATE_INDEX_NAME,
    CREATE_KEYPOINTS,
    CREATE_DESCRIPTORS,
    CREATE_MATCHES,
    CREATE_TWO_VIEW_GEOMETRIES,
];

/// The tables every COLMAP database has, from 3.x to 4.x.
pub(crate) const CORE_TABLES: [&str; 6] = [
    "cameras",
    "images",
    "keypoints",
    "descriptors",
    "matches",
    "two_view_geometries",
];

/// The columns of `images` that hold pose priors in 3.8/3.9 (w, x, y, z, then t).
pub(crate) const IMAGE_PRIOR_COLUMNS: [&str; 7] = [
    "prior_qw", "prior_qx", "prior_qy", "prior_qz", "prior_tx", "prior_ty", "prior_tz",
];

/// The optional blob columns of `two_view_geometries`, in this order.
pub(crate) const GEOMETRY_BLOB_COLUMNS: [&str; 5] = ["F", "E", "H", "qvec", "tvec"];

/// Which COLMAP version's schema a database has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum SchemaGeneration {
    /// COLMAP 3.8/3.9: priors in `images`.
    V3_8,
    /// COLMAP 3.10/3.11: `pose_priors` table, no prior columns in `images`.
    V3_10,
    /// COLMAP 3.12/3.13: rigs and frames tables.
    V3_12,
    /// COLMAP 4.x: `descriptors.type`; unset F/E/H/pose are stored as NULL.
    V4,
}

impl SchemaGeneration {
    /// A short label, e.g. `"3.12+"`.
    pub fn label(self) -> &'static str {
        match self {
            SchemaGeneration::V3_8 => "3.8/3.9",
            SchemaGeneration::V3_10 => "3.10/3.11",
            SchemaGeneration::V3_12 => "3.12/3.13",
            SchemaGeneration::V4 => "4.x",
        }
    }
}

/// One column as `PRAGMA table_info` reports it.
#[derive(Debug, Clone)]
pub(crate) struct ColumnInfo {
    pub name: String,
    pub not_null: bool,
    pub has_default: bool,
    pub primary_key: bool,
}

/// What an opened database holds: generation and the optional columns present.
#[derive(Debug, Clone)]
pub(crate) struct Schema {
    pub generation: SchemaGeneration,
    pub user_version: i64,
    /// All seven `images.prior_*` columns exist.
    pub image_priors: bool,
    /// `descriptors.type` exists.
    pub descriptor_type: bool,
    /// Which of F, E, H, qvec, tvec exist in `two_view_geometries`.
    pub geometry_blobs: [bool; 5],
    /// Per core table, a `NOT NULL` column without default that tiepoint does not
    /// know (inserting a row would fail or need a value tiepoint cannot choose).
    pub insert_blockers: Vec<(&'static str, String)>,
}

fn known_columns(table: &str) -> &'static [&'static str] {
    match table {
        "cameras" => &[
            "camera_id",
            "model",
            "width",
            "height",
            "params",
            "prior_focal_length",
        ],
        "images" => &[
            "image_id",
            "name",
            "camera_id",
            "prior_qw",
            "prior_qx",
            "prior_qy",
            "prior_qz",
            "prior_tx",
            "prior_ty",
            "prior_tz",
        ],
        "keypoints" | "matches" => &["image_id", "pair_id", "rows", "cols", "data"],
        "descriptors" => &["image_id", "rows", "cols", "data", "type"],
        "two_view_geometries" => &[
            "pair_id", "rows", "cols", "data", "config", "F", "E", "H", "qvec", "tvec",
        ],
        _ => &[],
    }
}

/// The columns every generation has and tiepoint reads.
fn required_columns(table: &str) -> &'static [&'static str] {
    match table {
        "cameras" => &[
            "camera_id",
            "model",
            "width",
            "height",
            "params",
            "prior_focal_length",
        ],
        "images" => &["image_id", "name", "camera_id"],
        "keypoints" | "descriptors" => &["image_id", "rows", "cols", "data"],
        "matches" => &["pair_id", "rows", "cols", "data"],
        "two_view_geometries" => &["pair_id", "rows", "cols", "data", "config"],
        _ => &[],
    }
}

pub(crate) fn table_names(conn: &Connection, ctx: &Ctx) -> Result<Vec<String>, DatabaseError> {
    let mut stmt = conn
        .prepare("SELECT name FROM sqlite_master WHERE type = 'table'")
        .map_err(|e| ctx.err("listing tables", e))?;
    let names = stmt
        .query_map([], |row| row.get::<_, String>(0))
        .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
        .map_err(|e| ctx.err("listing tables", e))?;
    Ok(names)
}

pub(crate) fn table_columns(
    conn: &Connection,
    ctx: &Ctx,
    table: &str,
) -> Result<Vec<ColumnInfo>, DatabaseError> {
    // Table names here are tiepoint's own constants, never user input.
    let sql = format!("PRAGMA table_info({table})");
    let context = format!("reading the columns of {table}");
    let mut stmt = conn.prepare(&sql).map_err(|e| ctx.err(&context, e))?;
    let cols = stmt
        .query_map([], |row| {
            Ok(ColumnInfo {
                name: row.get(1)?,
                not_null: row.get::<_, i64>(3)? != 0,
                has_default: !matches!(row.get_ref(4)?, rusqlite::types::ValueRef::Null),
                primary_key: row.get::<_, i64>(5)? != 0,
            })
        })
        .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
        .map_err(|e| ctx.err(&context, e))?;
    Ok(cols)
}

/// Reads the schema of an opened database that has at least one table.
pub(crate) fn inspect(conn: &Connection, ctx: &Ctx) -> Result<Schema, DatabaseError> {
    let tables = table_names(conn, ctx)?;
    let has = |t: &str| tables.iter().any(|n| n == t);
    let missing: Vec<String> = CORE_TABLES
        .iter()
        .filter(|t| !has(t))
        .map(|t| t.to_string())
        .collect();
    if !missing.is_empty() {
        return Err(DatabaseError::NotAColmapDatabase {
            path: ctx.path_buf(),
            missing,
        });
    }

    let mut image_priors = false;
    let mut descriptor_type = false;
    let mut geometry_blobs = [false; 5];
    let mut insert_blockers = Vec::new();
    for table in CORE_TABLES {
        let cols = table_columns(conn, ctx, table)?;
        let present = |c: &str| cols.iter().any(|ci| ci.name == c);
        for req in required_columns(table) {
            if !present(req) {
                return Err(DatabaseError::UnsupportedSchema {
                    path: ctx.path_buf(),
                    table,
                    column: req.to_string(),
                    reason: "a column every COLMAP 3.x/4.x database has is missing".into(),
                });
            }
        }
        for ci in &cols {
            let known = known_columns(table).contains(&ci.name.as_str());
            if !known && ci.not_null && !ci.has_default && !ci.primary_key {
                insert_blockers.push((table, ci.name.clone()));
            }
        }
        match table {
            "images" => image_priors = IMAGE_PRIOR_COLUMNS.iter().all(|c| present(c)),
            "descriptors" => descriptor_type = present("type"),
            "two_view_geometries" => {
                for (flag, name) in geometry_blobs.iter_mut().zip(GEOMETRY_BLOB_COLUMNS) {
                    *flag = present(name);
                }
            }
            _ => {}
        }
    }

    let rig_tables = ["rigs", "rig_sensors", "frames", "frame_data"];
    let generation = if descriptor_type {
        SchemaGeneration::V4
    } else if rig_tables.iter().any(|t| has(t)) {
        SchemaGeneration::V3_12
    } else if has("pose_priors") {
        SchemaGeneration::V3_10
    } else {
        SchemaGeneration::V3_8
    };
    let user_version = conn
        .query_row("PRAGMA user_version", [], |row| row.get::<_, i64>(0))
        .map_err(|e| ctx.err("reading user_version", e))?;
    Ok(Schema {
        generation,
        user_version,
        image_priors,
        descriptor_type,
        geometry_blobs,
        insert_blockers,
    })
}

/// Creates the COLMAP 3.8 tables in an empty database, inside one transaction.
pub(crate) fn create_3_8(conn: &Connection, ctx: &Ctx) -> Result<(), DatabaseError> {
    let mut sql = String::from("BEGIN IMMEDIATE;\n");
    for stmt in CREATE_3_8 {
        sql.push_str(stmt);
        sql.push_str(";\n");
    }
    sql.push_str(&format!(
        "PRAGMA user_version = {COLMAP_3_8_USER_VERSION};\nCOMMIT;"
    ));
    conn.execute_batch(&sql).map_err(|e| {
        let _ = conn.execute_batch("ROLLBACK");
        ctx.err("creating the COLMAP 3.8 tables", e)
    })
}
