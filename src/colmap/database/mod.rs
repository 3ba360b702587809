//! COLMAP's SQLite database: create it exactly as COLMAP 3.8 does, open any 3.8–4.x
//! database without changing its schema, read and write its rows.
//!
//! Decisions:
//! - [`Database::create`] makes a new file with COLMAP 3.8's schema (see [`schema`]);
//!   it refuses an existing path. [`Database::open`] never alters a schema; it detects
//!   the [`SchemaGeneration`] and writes only columns that schema has (no `prior_*`
//!   values into an `images` table without them, NULL for unset F/E/H/pose on 4.x).
//! - All writes go through a [`Writer`], one `BEGIN IMMEDIATE` transaction per batch
//!   ([`Writer::commit_batch`], [`Writer::commit`]); dropping a writer rolls back.
//! - Nothing existing is replaced unless the writer was made with `overwrite = true`.
//!   Without it an existing row (camera id, image name, keypoints, descriptors, pair)
//!   is left untouched and reported as [`WriteOutcome::Skipped`], and listed in the
//!   [`WriteReport`]; the caller decides whether that is partial success (exit 1).
//!   Replacing uses `UPDATE`, never delete-and-insert, so `ON DELETE CASCADE` rows
//!   (keypoints of an image, frames of a rig) are never touched.
//! - Pairs are keyed by `pair_id = 2147483647 * min(id1, id2) + max(id1, id2)`. Asked
//!   for (id1, id2) with id1 > id2, reads and writes swap the match columns and invert
//!   the geometry as COLMAP 3.8 does ([`TwoViewGeometry::inverted`]), so data always
//!   comes back oriented as asked.
//! - A second writer waits up to the busy timeout (10 s by default) and then fails
//!   with [`DatabaseError::Locked`], naming the file and, for starting and committing
//!   a write, how long it really waited (SQLite may report a lock at once). Every decoded blob is checked
//!   against its `rows`/`cols`; a disagreement is [`DatabaseError::Corrupt`] naming the
//!   table and row, never a panic or an oversized allocation.
//!
//! - On 3.12+ databases tiepoint writes no `rigs`/`frames` rows: an image it adds has
//!   no frame until COLMAP's own tools (feature extractor, `rig_configurator`) make one.
//!   tiepoint's usual flow adds pair rows to images COLMAP already registered.
//!
//! Pixel convention: keypoints are stored in COLMAP pixels, the centre of the first
//! pixel at (0.5, 0.5); this layer stores what it is given and converts nothing.
mod blob;
mod error;
pub mod schema;
mod types;
mod writer;

use std::path::{Path, PathBuf};
use std::time::Duration;

use rusqlite::{Connection, OpenFlags, OptionalExtension};

use crate::colmap::CameraModel;
use blob::{blob_or_null, check_shape, decode_f32, decode_f64, decode_fixed_f64, decode_u32};
use error::Ctx;
use schema::Schema;

pub use error::DatabaseError;
pub use schema::{SchemaGeneration, COLMAP_3_8_USER_VERSION};
pub use types::{
    image_ids_to_pair_id, pair_id_to_image_ids, should_swap_image_pair, CameraRecord, Descriptors,
    FeatureMatch, ImagePair, ImagePriors, ImageRecord, Keypoints, Mat3, RelativePose,
    TwoViewConfig, TwoViewGeometry, MAX_NUM_IMAGES,
};
pub use writer::{WriteOutcome, WriteReport, Writer};

/// How long a connection waits for another writer's lock by default.
pub const DEFAULT_BUSY_TIMEOUT: Duration = Duration::from_secs(10);

/// Connection settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OpenOptions {
    /// How long to wait for a lock held by another connection before failing with
    /// [`DatabaseError::Locked`].
    pub busy_timeout: Duration,
}

impl Default for OpenOptions {
    fn default() -> Self {
        Self {
            busy_timeout: DEFAULT_BUSY_TIMEOUT,
        }
    }
}

/// An open COLMAP database.
pub struct Database {
    conn: Connection,
    path: PathBuf,
    busy_timeout: Duration,
    schema: Schema,
}

impl std::fmt::Debug for Database {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Database")
            .field("path", &self.path)
            .field("generation", &self.schema.generation)
            .finish()
    }
}

type Result<T> = std::result::Result<T, DatabaseError>;

fn connect(path: &Path, flags: OpenFlags, options: &OpenOptions) -> Result<Connection> {
    let ctx = Ctx {
        path,
        busy_timeout: options.busy_timeout,
    };
    let conn = Connection::open_with_flags(path, flags).map_err(|e| ctx.err("opening", e))?;
    conn.busy_timeout(options.busy_timeout)
        .map_err(|e| ctx.err("setting the busy timeout", e))?;
    // COLMAP enables foreign keys on every connection; they are off by default.
    conn.execute_batch("PRAGMA foreign_keys=ON")
        .map_err(|e| ctx.err("enabling foreign keys", e))?;
    Ok(conn)
}

fn init_new(conn: &Connection, ctx: &Ctx) -> Result<()> {
    // As COLMAP 3.8: WAL journal (a property of the file), then the tables.
    conn.query_row("PRAGMA journal_mode=WAL", [], |row| row.get::<_, String>(0))
        .map_err(|e| ctx.err("setting WAL journal mode", e))?;
    schema::create_3_8(conn, ctx)
}

impl Database {
    /// Creates a new database with COLMAP 3.8's schema; fails if `path` exists.
    pub fn create(path: impl AsRef<Path>) -> Result<Self> {
        Self::create_with(path, &OpenOptions::default())
    }

    pub fn create_with(path: impl AsRef<Path>, options: &OpenOptions) -> Result<Self> {
        Self::create_claimed(path.as_ref(), options, true)
    }

    /// Claims `path` and initialises it. With `remove_on_error` a failed
    /// initialisation removes the file again; `open_or_create` passes false, since
    /// concurrent openers may already hold the claimed file open (removing it under
    /// them would leave them writing to an unlinked file).
    fn create_claimed(path: &Path, options: &OpenOptions, remove_on_error: bool) -> Result<Self> {
        // Claim the path atomically: never touch a file someone else made.
        match std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(path)
        {
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                return Err(DatabaseError::AlreadyExists {
                    path: path.to_path_buf(),
                })
            }
            Err(e) => {
                return Err(DatabaseError::InvalidInput {
                    path: path.to_path_buf(),
                    table: "-",
                    key: "path".into(),
                    what: format!("cannot create the file: {e}"),
                })
            }
        }
        let result = (|| {
            let conn = connect(path, OpenFlags::SQLITE_OPEN_READ_WRITE, options)?;
            let ctx = Ctx {
                path,
                busy_timeout: options.busy_timeout,
            };
            if let Err(e) = init_new(&conn, &ctx) {
                // A concurrent `open_or_create` may have initialised the file this
                // call claimed (creation is one transaction): then use its tables.
                if schema::table_names(&conn, &ctx)?.is_empty() {
                    return Err(e);
                }
            }
            Self::from_connection(conn, path, options)
        })();
        if result.is_err() && remove_on_error {
            // Only the file this call created (and its WAL side files) is removed.
            for suffix in ["", "-wal", "-shm"] {
                let mut p = path.as_os_str().to_owned();
                p.push(suffix);
                let _ = std::fs::remove_file(PathBuf::from(p));
            }
        }
        result
    }

    /// Opens an existing COLMAP database (any generation) without changing its schema.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        Self::open_with(path, &OpenOptions::default())
    }

    pub fn open_with(path: impl AsRef<Path>, options: &OpenOptions) -> Result<Self> {
        let path = path.as_ref();
        if !path.is_file() {
            return Err(DatabaseError::NotFound {
                path: path.to_path_buf(),
            });
        }
        let conn = connect(path, OpenFlags::SQLITE_OPEN_READ_WRITE, options)?;
        Self::from_connection(conn, path, options)
    }

    /// Opens an existing COLMAP database for reading only (e.g. another run's database
    /// that supplies pairs); any write through it fails.
    pub fn open_read_only(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        if !path.is_file() {
            return Err(DatabaseError::NotFound {
                path: path.to_path_buf(),
            });
        }
        let options = OpenOptions::default();
        let conn = connect(path, OpenFlags::SQLITE_OPEN_READ_ONLY, &options)?;
        Self::from_connection(conn, path, &options)
    }

    /// Copies the whole database (a WAL included) to the new file `to`, with SQLite's
    /// `VACUUM INTO`.
    pub fn copy_to(&self, to: &Path) -> rusqlite::Result<()> {
        self.conn
            .execute("VACUUM INTO ?1", [to.to_string_lossy().as_ref()])
            .map(|_| ())
    }

    /// Opens `path` if it exists, else creates it. An existing SQLite file without any
    /// table (e.g. an empty file) receives COLMAP 3.8's tables.
    pub fn open_or_create(path: impl AsRef<Path>) -> Result<Self> {
        Self::open_or_create_with(path, &OpenOptions::default())
    }

    pub fn open_or_create_with(path: impl AsRef<Path>, options: &OpenOptions) -> Result<Self> {
        let path = path.as_ref();
        // Several openers racing on a brand-new file can see it half made (claimed but
        // not yet in WAL mode, or the WAL switch in progress): SQLite then reports a
        // lock or an I/O error at once instead of waiting. Such errors during the
        // first moments of a new file are retried within the busy timeout.
        let started = std::time::Instant::now();
        let was_new = !path.exists();
        loop {
            match Self::open_or_create_once(path, options) {
                Err(e)
                    if was_new
                        && started.elapsed() < options.busy_timeout
                        && matches!(
                            e,
                            DatabaseError::Locked { .. } | DatabaseError::Sqlite { .. }
                        ) =>
                {
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
                other => return other,
            }
        }
    }

    fn open_or_create_once(path: &Path, options: &OpenOptions) -> Result<Self> {
        if !path.exists() {
            match Self::create_claimed(path, options, false) {
                // Another process created it between the check and the claim.
                Err(DatabaseError::AlreadyExists { .. }) => {}
                other => return other,
            }
        }
        let conn = connect(path, OpenFlags::SQLITE_OPEN_READ_WRITE, options)?;
        let ctx = Ctx {
            path,
            busy_timeout: options.busy_timeout,
        };
        if schema::table_names(&conn, &ctx)?.is_empty() {
            if let Err(e) = init_new(&conn, &ctx) {
                // Another process that claimed the path first may have created the
                // tables meanwhile (its creation is one transaction): then use them.
                if schema::table_names(&conn, &ctx)?.is_empty() {
                    return Err(e);
                }
            }
        }
        Self::from_connection(conn, path, options)
    }

    /// A new in-memory database with COLMAP 3.8's schema (tests).
    pub fn in_memory() -> Result<Self> {
        let path = Path::new(":memory:");
        let options = OpenOptions::default();
        let conn = connect(path, OpenFlags::default(), &options)?;
        let ctx = Ctx {
            path,
            busy_timeout: options.busy_timeout,
        };
        schema::create_3_8(&conn, &ctx)?;
        Self::from_connection(conn, path, &options)
    }

    /// Wraps an existing connection (for example one a test made with a newer schema).
    pub fn from_connection(conn: Connection, path: &Path, options: &OpenOptions) -> Result<Self> {
        let ctx = Ctx {
            path,
            busy_timeout: options.busy_timeout,
        };
        conn.busy_timeout(options.busy_timeout)
            .map_err(|e| ctx.err("setting the busy timeout", e))?;
        let schema = schema::inspect(&conn, &ctx)?;
        Ok(Self {
            conn,
            path: path.to_path_buf(),
            busy_timeout: options.busy_timeout,
            schema,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn generation(&self) -> SchemaGeneration {
        self.schema.generation
    }

    /// `PRAGMA user_version` as found when opening.
    pub fn user_version(&self) -> i64 {
        self.schema.user_version
    }

    /// Whether `images` has the 3.8/3.9 prior columns.
    pub fn has_image_priors(&self) -> bool {
        self.schema.image_priors
    }

    /// A writer: one transaction per batch. Without `overwrite`, existing rows are
    /// skipped (and reported), never replaced.
    pub fn writer(&mut self, overwrite: bool) -> Result<Writer<'_>> {
        Writer::begin(self, overwrite)
    }

    pub(crate) fn ctx(&self) -> Ctx<'_> {
        Ctx {
            path: &self.path,
            busy_timeout: self.busy_timeout,
        }
    }

    pub(crate) fn conn(&self) -> &Connection {
        &self.conn
    }

    pub(crate) fn schema(&self) -> &Schema {
        &self.schema
    }

    fn corrupt(&self, table: &'static str, key: String, what: impl ToString) -> DatabaseError {
        DatabaseError::Corrupt {
            path: self.path.clone(),
            table,
            key,
            what: what.to_string(),
        }
    }

    // ---------------------------------------------------------------- cameras

    fn camera_from_row(&self, row: &rusqlite::Row<'_>) -> Result<CameraRecord> {
        let ctx = self.ctx();
        let get = |i: usize| {
            row.get::<_, i64>(i)
                .map_err(|e| ctx.err("reading cameras", e))
        };
        let raw_id = get(0)?;
        let key = format!("camera_id {raw_id}");
        let camera_id = u32::try_from(raw_id)
            .map_err(|_| self.corrupt("cameras", key.clone(), "camera_id is out of range"))?;
        let model_id = get(1)?;
        let model = CameraModel::from_id(model_id).ok_or_else(|| {
            self.corrupt(
                "cameras",
                key.clone(),
                format!("unknown camera model id {model_id}"),
            )
        })?;
        let width = u64::try_from(get(2)?)
            .map_err(|_| self.corrupt("cameras", key.clone(), "negative width"))?;
        let height = u64::try_from(get(3)?)
            .map_err(|_| self.corrupt("cameras", key.clone(), "negative height"))?;
        let params_ref = row.get_ref(4).map_err(|e| ctx.err("reading cameras", e))?;
        let bytes = blob_or_null(params_ref)
            .map_err(|e| self.corrupt("cameras", key.clone(), format!("params: {e}")))?
            .unwrap_or(&[]);
        let want = model.num_params() * 8;
        if bytes.len() != want {
            return Err(self.corrupt(
                "cameras",
                key,
                format!(
                    "params blob has {} bytes, model {} needs {} doubles ({want} bytes)",
                    bytes.len(),
                    model.name(),
                    model.num_params()
                ),
            ));
        }
        Ok(CameraRecord {
            camera_id,
            model,
            width,
            height,
            params: decode_f64(bytes),
            prior_focal_length: get(5)? != 0,
        })
    }

    /// Every camera, by id.
    pub fn cameras(&self) -> Result<Vec<CameraRecord>> {
        let sql = "SELECT camera_id, model, width, height, params, prior_focal_length \
                   FROM cameras ORDER BY camera_id";
        self.collect_rows(sql, [], "reading cameras", |db, row| {
            db.camera_from_row(row)
        })
    }

    pub fn camera(&self, camera_id: u32) -> Result<Option<CameraRecord>> {
        let sql = "SELECT camera_id, model, width, height, params, prior_focal_length \
                   FROM cameras WHERE camera_id = ?1";
        let rows = self.collect_rows(
            sql,
            [i64::from(camera_id)],
            "reading a camera",
            |db, row| db.camera_from_row(row),
        )?;
        Ok(rows.into_iter().next())
    }

    // ----------------------------------------------------------------- images

    fn image_columns(&self) -> &'static str {
        if self.schema.image_priors {
            "image_id, name, camera_id, prior_qw, prior_qx, prior_qy, prior_qz, \
             prior_tx, prior_ty, prior_tz"
        } else {
            "image_id, name, camera_id"
        }
    }

    fn image_from_row(&self, row: &rusqlite::Row<'_>) -> Result<ImageRecord> {
        let ctx = self.ctx();
        let raw_id: i64 = row.get(0).map_err(|e| ctx.err("reading images", e))?;
        let key = format!("image_id {raw_id}");
        let image_id = u32::try_from(raw_id)
            .map_err(|_| self.corrupt("images", key.clone(), "image_id is out of range"))?;
        let name: String = row
            .get(1)
            .map_err(|e| self.corrupt("images", key.clone(), format!("name: {e}")))?;
        let raw_cam: i64 = row.get(2).map_err(|e| ctx.err("reading images", e))?;
        let camera_id = u32::try_from(raw_cam)
            .map_err(|_| self.corrupt("images", key.clone(), "camera_id is out of range"))?;
        let priors = if self.schema.image_priors {
            let mut v = [f64::NAN; 7];
            for (i, slot) in v.iter_mut().enumerate() {
                let value: Option<f64> = row
                    .get(3 + i)
                    .map_err(|e| self.corrupt("images", key.clone(), format!("prior: {e}")))?;
                *slot = value.unwrap_or(f64::NAN);
            }
            if v.iter().all(|x| x.is_nan()) {
                None
            } else {
                Some(ImagePriors {
                    qvec: [v[0], v[1], v[2], v[3]],
                    tvec: [v[4], v[5], v[6]],
                })
            }
        } else {
            None
        };
        Ok(ImageRecord {
            image_id,
            name,
            camera_id,
            priors,
        })
    }

    /// Every image, by id.
    pub fn images(&self) -> Result<Vec<ImageRecord>> {
        let sql = format!(
            "SELECT {} FROM images ORDER BY image_id",
            self.image_columns()
        );
        self.collect_rows(&sql, [], "reading images", |db, row| db.image_from_row(row))
    }

    pub fn image(&self, image_id: u32) -> Result<Option<ImageRecord>> {
        let sql = format!(
            "SELECT {} FROM images WHERE image_id = ?1",
            self.image_columns()
        );
        let rows = self.collect_rows(
            &sql,
            [i64::from(image_id)],
            "reading an image",
            |db, row| db.image_from_row(row),
        )?;
        Ok(rows.into_iter().next())
    }

    pub fn image_by_name(&self, name: &str) -> Result<Option<ImageRecord>> {
        let sql = format!(
            "SELECT {} FROM images WHERE name = ?1",
            self.image_columns()
        );
        let rows = self.collect_rows(&sql, [name], "reading an image", |db, row| {
            db.image_from_row(row)
        })?;
        Ok(rows.into_iter().next())
    }

    // -------------------------------------------------------------- features

    /// Keypoints of an image, `None` when it has no row.
    pub fn keypoints(&self, image_id: u32) -> Result<Option<Keypoints>> {
        let sql = "SELECT rows, cols, data FROM keypoints WHERE image_id = ?1";
        let key = format!("image_id {image_id}");
        let rows = self.collect_rows(
            sql,
            [i64::from(image_id)],
            "reading keypoints",
            |db, row| {
                let (rows, cols, bytes) = db.shaped_blob(row, "keypoints", &key)?;
                let (_, c) = check_shape(rows, cols, 4, bytes)
                    .map_err(|e| db.corrupt("keypoints", key.clone(), e))?;
                let data = decode_f32(bytes.unwrap_or(&[]));
                let cols_ok = if rows == 0 && c == 0 { 2 } else { c };
                Keypoints::new(cols_ok, data).ok_or_else(|| {
                    db.corrupt(
                        "keypoints",
                        key.clone(),
                        format!("cols = {c}; COLMAP keypoints have 2, 4 or 6 columns"),
                    )
                })
            },
        )?;
        Ok(rows.into_iter().next())
    }

    /// Descriptors of an image, `None` when it has no row.
    pub fn descriptors(&self, image_id: u32) -> Result<Option<Descriptors>> {
        let sql = if self.schema.descriptor_type {
            "SELECT rows, cols, data, type FROM descriptors WHERE image_id = ?1"
        } else {
            "SELECT rows, cols, data FROM descriptors WHERE image_id = ?1"
        };
        let key = format!("image_id {image_id}");
        let with_type = self.schema.descriptor_type;
        let rows = self.collect_rows(
            sql,
            [i64::from(image_id)],
            "reading descriptors",
            |db, row| {
                let (rows, cols, bytes) = db.shaped_blob(row, "descriptors", &key)?;
                let (_, c) = check_shape(rows, cols, 1, bytes)
                    .map_err(|e| db.corrupt("descriptors", key.clone(), e))?;
                let feature_type = if with_type {
                    Some(row.get::<_, i64>(3).map_err(|e| {
                        db.corrupt("descriptors", key.clone(), format!("type: {e}"))
                    })?)
                } else {
                    None
                };
                let data = bytes.unwrap_or(&[]).to_vec();
                let cols_ok = if rows == 0 && c == 0 { 128 } else { c };
                Descriptors::new(cols_ok, data, feature_type)
                    .ok_or_else(|| db.corrupt("descriptors", key.clone(), "zero columns"))
            },
        )?;
        Ok(rows.into_iter().next())
    }

    // --------------------------------------------------------------- pairs

    /// Raw matches of a pair, oriented as (image_id1, image_id2); `None` without a row.
    pub fn matches(&self, image_id1: u32, image_id2: u32) -> Result<Option<Vec<FeatureMatch>>> {
        let pair_id = image_ids_to_pair_id(image_id1, image_id2);
        let sql = "SELECT pair_id, rows, cols, data FROM matches WHERE pair_id = ?1";
        let rows =
            self.collect_rows(sql, [pair_id_sql(pair_id)], "reading matches", |db, row| {
                db.matches_from_row(row, "matches")
            })?;
        Ok(rows.into_iter().next().map(|(_, m)| {
            if should_swap_image_pair(image_id1, image_id2) {
                m.into_iter().map(|x| [x[1], x[0]]).collect()
            } else {
                m
            }
        }))
    }

    /// Every `matches` row as stored: ((smaller id, larger id), matches), by pair id.
    pub fn all_matches(&self) -> Result<Vec<(ImagePair, Vec<FeatureMatch>)>> {
        let sql = "SELECT pair_id, rows, cols, data FROM matches ORDER BY pair_id";
        self.collect_rows(sql, [], "reading matches", |db, row| {
            let (pair_id, m) = db.matches_from_row(row, "matches")?;
            Ok((pair_id_to_image_ids(pair_id), m))
        })
    }

    fn geometry_columns(&self) -> String {
        let mut cols = String::from("pair_id, rows, cols, data, config");
        for (present, name) in self
            .schema
            .geometry_blobs
            .iter()
            .zip(schema::GEOMETRY_BLOB_COLUMNS)
        {
            cols.push_str(", ");
            cols.push_str(if *present { name } else { "NULL" });
        }
        cols
    }

    /// The verified geometry of a pair, oriented as (image_id1, image_id2).
    pub fn two_view_geometry(
        &self,
        image_id1: u32,
        image_id2: u32,
    ) -> Result<Option<TwoViewGeometry>> {
        let pair_id = image_ids_to_pair_id(image_id1, image_id2);
        let sql = format!(
            "SELECT {} FROM two_view_geometries WHERE pair_id = ?1",
            self.geometry_columns()
        );
        let rows = self.collect_rows(
            &sql,
            [pair_id_sql(pair_id)],
            "reading two_view_geometries",
            |db, row| db.geometry_from_row(row),
        )?;
        Ok(rows.into_iter().next().map(|(_, g)| {
            if should_swap_image_pair(image_id1, image_id2) {
                g.inverted()
            } else {
                g
            }
        }))
    }

    /// Every `two_view_geometries` row as stored: ((smaller id, larger id), geometry).
    pub fn all_two_view_geometries(&self) -> Result<Vec<(ImagePair, TwoViewGeometry)>> {
        let sql = format!(
            "SELECT {} FROM two_view_geometries ORDER BY pair_id",
            self.geometry_columns()
        );
        self.collect_rows(&sql, [], "reading two_view_geometries", |db, row| {
            let (pair_id, g) = db.geometry_from_row(row)?;
            Ok((pair_id_to_image_ids(pair_id), g))
        })
    }

    fn pair_key(pair_id: i64) -> String {
        match u64::try_from(pair_id) {
            Ok(p) => {
                let (a, b) = pair_id_to_image_ids(p);
                format!("pair_id {pair_id} (images {a}, {b})")
            }
            Err(_) => format!("pair_id {pair_id}"),
        }
    }

    fn matches_from_row(
        &self,
        row: &rusqlite::Row<'_>,
        table: &'static str,
    ) -> Result<(u64, Vec<FeatureMatch>)> {
        let raw: i64 = row.get(0).map_err(|e| self.ctx().err("reading pairs", e))?;
        let key = Self::pair_key(raw);
        let pair_id =
            u64::try_from(raw).map_err(|_| self.corrupt(table, key.clone(), "negative pair_id"))?;
        let rows: i64 = row
            .get(1)
            .map_err(|e| self.corrupt(table, key.clone(), format!("rows: {e}")))?;
        let cols: i64 = row
            .get(2)
            .map_err(|e| self.corrupt(table, key.clone(), format!("cols: {e}")))?;
        let data = row
            .get_ref(3)
            .map_err(|e| self.ctx().err("reading pairs", e))?;
        let bytes = blob_or_null(data).map_err(|e| self.corrupt(table, key.clone(), e))?;
        // COLMAP writes an empty match list as rows = 0 (cols 2) and NULL data.
        if rows == 0 && bytes.is_none_or(|b| b.is_empty()) {
            return Ok((pair_id, Vec::new()));
        }
        if cols != 2 {
            return Err(self.corrupt(table, key, format!("cols = {cols}; matches have 2 columns")));
        }
        check_shape(rows, cols, 4, bytes).map_err(|e| self.corrupt(table, key, e))?;
        let flat = decode_u32(bytes.unwrap_or(&[]));
        Ok((
            pair_id,
            flat.chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
        ))
    }

    fn geometry_from_row(&self, row: &rusqlite::Row<'_>) -> Result<(u64, TwoViewGeometry)> {
        const T: &str = "two_view_geometries";
        let (pair_id, inlier_matches) = self.matches_from_row(row, T)?;
        let key = Self::pair_key(pair_id as i64);
        let config_id: i64 = row
            .get(4)
            .map_err(|e| self.corrupt(T, key.clone(), format!("config: {e}")))?;
        let config = TwoViewConfig::from_id(config_id)
            .ok_or_else(|| self.corrupt(T, key.clone(), format!("unknown config {config_id}")))?;
        let blob_at = |i: usize, name: &str| -> Result<Option<&[u8]>> {
            let v = row
                .get_ref(i)
                .map_err(|e| self.ctx().err("reading two_view_geometries", e))?;
            blob_or_null(v).map_err(|e| self.corrupt(T, key.clone(), format!("{name}: {e}")))
        };
        let mat = |i: usize, name: &str| -> Result<Option<Mat3>> {
            decode_fixed_f64::<9>(blob_at(i, name)?)
                .map_err(|e| self.corrupt(T, key.clone(), format!("{name}: {e}")))
        };
        let f = mat(5, "F")?;
        let e = mat(6, "E")?;
        let h = mat(7, "H")?;
        let qvec = decode_fixed_f64::<4>(blob_at(8, "qvec")?)
            .map_err(|e| self.corrupt(T, key.clone(), format!("qvec: {e}")))?;
        let tvec = decode_fixed_f64::<3>(blob_at(9, "tvec")?)
            .map_err(|e| self.corrupt(T, key.clone(), format!("tvec: {e}")))?;
        let cam2_from_cam1 = match (qvec, tvec) {
            (Some(qvec), Some(tvec)) => Some(RelativePose { qvec, tvec }),
            (None, None) => None,
            _ => {
                return Err(self.corrupt(T, key, "only one of qvec and tvec is stored"));
            }
        };
        Ok((
            pair_id,
            TwoViewGeometry {
                config,
                inlier_matches,
                f,
                e,
                h,
                cam2_from_cam1,
            },
        ))
    }

    fn shaped_blob<'r>(
        &self,
        row: &'r rusqlite::Row<'_>,
        table: &'static str,
        key: &str,
    ) -> Result<(i64, i64, Option<&'r [u8]>)> {
        let rows: i64 = row
            .get(0)
            .map_err(|e| self.corrupt(table, key.to_string(), format!("rows: {e}")))?;
        let cols: i64 = row
            .get(1)
            .map_err(|e| self.corrupt(table, key.to_string(), format!("cols: {e}")))?;
        let data = row
            .get_ref(2)
            .map_err(|e| self.ctx().err("reading blobs", e))?;
        let bytes = blob_or_null(data).map_err(|e| self.corrupt(table, key.to_string(), e))?;
        Ok((rows, cols, bytes))
    }

    fn collect_rows<T, P: rusqlite::Params>(
        &self,
        sql: &str,
        params: P,
        context: &str,
        mut f: impl FnMut(&Self, &rusqlite::Row<'_>) -> Result<T>,
    ) -> Result<Vec<T>> {
        let ctx = self.ctx();
        let mut stmt = self
            .conn
            .prepare_cached(sql)
            .map_err(|e| ctx.err(context, e))?;
        let mut rows = stmt.query(params).map_err(|e| ctx.err(context, e))?;
        let mut out = Vec::new();
        while let Some(row) = rows.next().map_err(|e| ctx.err(context, e))? {
            out.push(f(self, row)?);
        }
        Ok(out)
    }

    pub(crate) fn exists(&self, sql: &str, key: i64, context: &str) -> Result<bool> {
        self.conn
            .query_row(sql, [key], |_| Ok(()))
            .optional()
            .map(|o| o.is_some())
            .map_err(|e| self.ctx().err(context, e))
    }
}

/// Pair ids fit SQLite's signed 64-bit integers (the largest is below 2^62).
pub(crate) fn pair_id_sql(pair_id: u64) -> i64 {
    i64::try_from(pair_id).unwrap_or(i64::MAX)
}

#[cfg(test)]
mod tests;
