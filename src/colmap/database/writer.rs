//! Batched, transactional writes (see the module docs of [`super`] for the rules).
use rusqlite::types::Value;
use rusqlite::ToSql;

use super::blob::{encode_f32, encode_f64, encode_matches, null_if_empty};
use super::schema::SchemaGeneration;
use super::types::{
    image_ids_to_pair_id, should_swap_image_pair, CameraRecord, Descriptors, FeatureMatch,
    ImageRecord, Keypoints, TwoViewGeometry, MAX_NUM_IMAGES,
};
use super::{pair_id_sql, Database, DatabaseError, Result};

/// What one write did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WriteOutcome {
    /// A new row.
    Inserted,
    /// An existing row was updated in place (writer made with `overwrite`).
    Replaced,
    /// A row existed and was left untouched (writer made without `overwrite`).
    Skipped,
}

/// What a writer did, over all its batches.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WriteReport {
    pub inserted: usize,
    pub replaced: usize,
    /// One line per skipped row, e.g. `"matches of images 1 and 2 exist"`.
    pub skipped: Vec<String>,
}

/// A write transaction on a [`Database`]. Dropping it without [`Writer::commit`]
/// rolls back everything since the last [`Writer::commit_batch`].
pub struct Writer<'a> {
    db: &'a mut Database,
    overwrite: bool,
    open: bool,
    report: WriteReport,
}

impl std::fmt::Debug for Writer<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Writer")
            .field("path", &self.db.path())
            .field("overwrite", &self.overwrite)
            .field("report", &self.report)
            .finish()
    }
}

impl Drop for Writer<'_> {
    fn drop(&mut self) {
        if self.open {
            let _ = self.db.conn().execute_batch("ROLLBACK");
        }
    }
}

fn opt_blob(bytes: Option<Vec<u8>>) -> Value {
    bytes.map_or(Value::Null, Value::Blob)
}

impl<'a> Writer<'a> {
    pub(crate) fn begin(db: &'a mut Database, overwrite: bool) -> Result<Self> {
        let started = std::time::Instant::now();
        db.conn().execute_batch("BEGIN IMMEDIATE").map_err(|e| {
            db.ctx()
                .err_since("starting a write transaction", e, started)
        })?;
        Ok(Self {
            db,
            overwrite,
            open: true,
            report: WriteReport::default(),
        })
    }

    /// The database, for reads inside the transaction (they see its writes).
    pub fn database(&self) -> &Database {
        self.db
    }

    /// What was written so far.
    pub fn report(&self) -> &WriteReport {
        &self.report
    }

    /// Commits the current batch and starts the next one.
    pub fn commit_batch(&mut self) -> Result<()> {
        self.commit_inner()?;
        let started = std::time::Instant::now();
        self.db
            .conn()
            .execute_batch("BEGIN IMMEDIATE")
            .map_err(|e| {
                self.db
                    .ctx()
                    .err_since("starting a write transaction", e, started)
            })?;
        self.open = true;
        Ok(())
    }

    /// Commits and ends the writer.
    pub fn commit(mut self) -> Result<WriteReport> {
        self.commit_inner()?;
        Ok(std::mem::take(&mut self.report))
    }

    fn commit_inner(&mut self) -> Result<()> {
        let started = std::time::Instant::now();
        match self.db.conn().execute_batch("COMMIT") {
            Ok(()) => {
                self.open = false;
                Ok(())
            }
            Err(e) => Err(self.db.ctx().err_since("committing", e, started)),
        }
    }

    fn invalid(&self, table: &'static str, key: String, what: impl ToString) -> DatabaseError {
        DatabaseError::InvalidInput {
            path: self.db.path().to_path_buf(),
            table,
            key,
            what: what.to_string(),
        }
    }

    fn check_insertable(&self, table: &'static str) -> Result<()> {
        if let Some((_, column)) = self
            .db
            .schema()
            .insert_blockers
            .iter()
            .find(|(t, _)| *t == table)
        {
            return Err(DatabaseError::UnsupportedSchema {
                path: self.db.path().to_path_buf(),
                table,
                column: column.clone(),
                reason: "NOT NULL without a default, and unknown to tiepoint".into(),
            });
        }
        Ok(())
    }

    fn execute(&self, sql: &str, params: &[&dyn ToSql], context: &str) -> Result<usize> {
        let mut stmt = self
            .db
            .conn()
            .prepare_cached(sql)
            .map_err(|e| self.db.ctx().err(context, e))?;
        stmt.execute(params)
            .map_err(|e| self.db.ctx().err(context, e))
    }

    fn count(&mut self, outcome: WriteOutcome, what: impl FnOnce() -> String) -> WriteOutcome {
        match outcome {
            WriteOutcome::Inserted => self.report.inserted += 1,
            WriteOutcome::Replaced => self.report.replaced += 1,
            WriteOutcome::Skipped => self.report.skipped.push(what()),
        }
        outcome
    }

    // ---------------------------------------------------------------- cameras

    fn check_camera(&self, camera: &CameraRecord, key: &str) -> Result<()> {
        if camera.params.len() != camera.model.num_params() {
            return Err(self.invalid(
                "cameras",
                key.to_string(),
                format!(
                    "model {} takes {} parameters, got {}",
                    camera.model.name(),
                    camera.model.num_params(),
                    camera.params.len()
                ),
            ));
        }
        if i64::try_from(camera.width).is_err() || i64::try_from(camera.height).is_err() {
            return Err(self.invalid("cameras", key.to_string(), "width/height too large"));
        }
        Ok(())
    }

    /// Adds a camera under a new id the database assigns (`camera.camera_id` is
    /// ignored); returns the id.
    pub fn add_camera(&mut self, camera: &CameraRecord) -> Result<u32> {
        self.check_insertable("cameras")?;
        self.check_camera(camera, "new camera")?;
        let params = encode_f64(&camera.params);
        self.execute(
            "INSERT INTO cameras(camera_id, model, width, height, params, prior_focal_length) \
             VALUES(NULL, ?1, ?2, ?3, ?4, ?5)",
            &[
                &i64::from(camera.model.id()),
                &(camera.width as i64),
                &(camera.height as i64),
                &params,
                &i64::from(camera.prior_focal_length),
            ],
            "adding a camera",
        )?;
        let id = self.db.conn().last_insert_rowid();
        self.report.inserted += 1;
        u32::try_from(id)
            .map_err(|_| self.invalid("cameras", format!("camera_id {id}"), "id out of range"))
    }

    /// Writes a camera under `camera.camera_id`.
    pub fn write_camera(&mut self, camera: &CameraRecord) -> Result<WriteOutcome> {
        let key = format!("camera_id {}", camera.camera_id);
        self.check_camera(camera, &key)?;
        let id = i64::from(camera.camera_id);
        let exists = self.db.exists(
            "SELECT 1 FROM cameras WHERE camera_id = ?1",
            id,
            "reading cameras",
        )?;
        let params = encode_f64(&camera.params);
        let values: [&dyn ToSql; 6] = [
            &id,
            &i64::from(camera.model.id()),
            &(camera.width as i64),
            &(camera.height as i64),
            &params,
            &i64::from(camera.prior_focal_length),
        ];
        let outcome = if !exists {
            self.check_insertable("cameras")?;
            self.execute(
                "INSERT INTO cameras(camera_id, model, width, height, params, prior_focal_length) \
                 VALUES(?1, ?2, ?3, ?4, ?5, ?6)",
                &values,
                "writing a camera",
            )?;
            WriteOutcome::Inserted
        } else if self.overwrite {
            self.execute(
                "UPDATE cameras SET model = ?2, width = ?3, height = ?4, params = ?5, \
                 prior_focal_length = ?6 WHERE camera_id = ?1",
                &values,
                "updating a camera",
            )?;
            WriteOutcome::Replaced
        } else {
            WriteOutcome::Skipped
        };
        Ok(self.count(outcome, || format!("camera {} exists", camera.camera_id)))
    }

    // ----------------------------------------------------------------- images

    fn prior_values(&self, image: &ImageRecord, key: &str) -> Result<Option<[Value; 7]>> {
        let schema = self.db.schema();
        match (&image.priors, schema.image_priors) {
            (_, true) => {
                let v = image.priors.map_or([f64::NAN; 7], |p| p.values());
                // NaN is NULL, as COLMAP binds it.
                Ok(Some(v.map(|x| {
                    if x.is_nan() {
                        Value::Null
                    } else {
                        Value::Real(x)
                    }
                })))
            }
            (None, false) => Ok(None),
            (Some(_), false) => Err(self.invalid(
                "images",
                key.to_string(),
                format!(
                    "this {} schema has no prior columns in images (priors live in \
                     pose_priors, which tiepoint does not write)",
                    schema.generation.label()
                ),
            )),
        }
    }

    fn check_image(&self, image: &ImageRecord, key: &str) -> Result<()> {
        if image.name.is_empty() {
            return Err(self.invalid("images", key.to_string(), "empty image name"));
        }
        let camera_exists = self.db.exists(
            "SELECT 1 FROM cameras WHERE camera_id = ?1",
            i64::from(image.camera_id),
            "reading cameras",
        )?;
        if !camera_exists {
            return Err(self.invalid(
                "images",
                key.to_string(),
                format!("camera {} does not exist", image.camera_id),
            ));
        }
        Ok(())
    }

    fn insert_image(&mut self, id: Option<i64>, image: &ImageRecord, key: &str) -> Result<i64> {
        self.check_insertable("images")?;
        let priors = self.prior_values(image, key)?;
        let id_value = id.map_or(Value::Null, Value::Integer);
        let cam = i64::from(image.camera_id);
        match priors {
            Some(p) => self.execute(
                "INSERT INTO images(image_id, name, camera_id, prior_qw, prior_qx, prior_qy, \
                 prior_qz, prior_tx, prior_ty, prior_tz) \
                 VALUES(?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)",
                &[
                    &id_value,
                    &image.name,
                    &cam,
                    &p[0],
                    &p[1],
                    &p[2],
                    &p[3],
                    &p[4],
                    &p[5],
                    &p[6],
                ],
                "adding an image",
            )?,
            None => self.execute(
                "INSERT INTO images(image_id, name, camera_id) VALUES(?1, ?2, ?3)",
                &[&id_value, &image.name, &cam],
                "adding an image",
            )?,
        };
        Ok(self.db.conn().last_insert_rowid())
    }

    fn update_image(&mut self, id: i64, image: &ImageRecord, key: &str) -> Result<()> {
        let priors = self.prior_values(image, key)?;
        let cam = i64::from(image.camera_id);
        match priors {
            Some(p) => self.execute(
                "UPDATE images SET name = ?2, camera_id = ?3, prior_qw = ?4, prior_qx = ?5, \
                 prior_qy = ?6, prior_qz = ?7, prior_tx = ?8, prior_ty = ?9, prior_tz = ?10 \
                 WHERE image_id = ?1",
                &[
                    &id,
                    &image.name,
                    &cam,
                    &p[0],
                    &p[1],
                    &p[2],
                    &p[3],
                    &p[4],
                    &p[5],
                    &p[6],
                ],
                "updating an image",
            )?,
            None => self.execute(
                "UPDATE images SET name = ?2, camera_id = ?3 WHERE image_id = ?1",
                &[&id, &image.name, &cam],
                "updating an image",
            )?,
        };
        Ok(())
    }

    /// Adds an image by name under an id the database assigns (`image.image_id` is
    /// ignored). If the name exists, returns its id: skipped, or with `overwrite` its
    /// camera and priors updated.
    pub fn add_image(&mut self, image: &ImageRecord) -> Result<(u32, WriteOutcome)> {
        let key = format!("image {:?}", image.name);
        self.check_image(image, &key)?;
        if let Some(existing) = self.db.image_by_name(&image.name)? {
            let outcome = if self.overwrite {
                self.update_image(i64::from(existing.image_id), image, &key)?;
                WriteOutcome::Replaced
            } else {
                WriteOutcome::Skipped
            };
            let outcome = self.count(outcome, || format!("image {:?} exists", image.name));
            return Ok((existing.image_id, outcome));
        }
        let id = self.insert_image(None, image, &key)?;
        self.report.inserted += 1;
        let id = u32::try_from(id).map_err(|_| self.invalid("images", key, "id out of range"))?;
        Ok((id, WriteOutcome::Inserted))
    }

    /// Writes an image under `image.image_id` (below 2147483647, COLMAP's limit).
    pub fn write_image(&mut self, image: &ImageRecord) -> Result<WriteOutcome> {
        let key = format!("image_id {}", image.image_id);
        if u64::from(image.image_id) >= MAX_NUM_IMAGES {
            return Err(self.invalid("images", key, "image ids must be below 2147483647"));
        }
        self.check_image(image, &key)?;
        let id = i64::from(image.image_id);
        if let Some(other) = self.db.image_by_name(&image.name)? {
            if other.image_id != image.image_id {
                return Err(self.invalid(
                    "images",
                    key,
                    format!("name {:?} belongs to image {}", image.name, other.image_id),
                ));
            }
        }
        let exists = self.db.exists(
            "SELECT 1 FROM images WHERE image_id = ?1",
            id,
            "reading images",
        )?;
        let outcome = if !exists {
            self.insert_image(Some(id), image, &key)?;
            WriteOutcome::Inserted
        } else if self.overwrite {
            self.update_image(id, image, &key)?;
            WriteOutcome::Replaced
        } else {
            WriteOutcome::Skipped
        };
        Ok(self.count(outcome, || format!("image {} exists", image.image_id)))
    }

    // --------------------------------------------------------------- features

    fn require_image(&self, table: &'static str, image_id: u32) -> Result<()> {
        if self.db.image(image_id)?.is_none() {
            return Err(self.invalid(
                table,
                format!("image_id {image_id}"),
                "no such image in the images table",
            ));
        }
        Ok(())
    }

    /// Writes the keypoints of an image (COLMAP pixels, first pixel centre 0.5).
    pub fn write_keypoints(
        &mut self,
        image_id: u32,
        keypoints: &Keypoints,
    ) -> Result<WriteOutcome> {
        self.require_image("keypoints", image_id)?;
        let id = i64::from(image_id);
        let exists = self.db.exists(
            "SELECT 1 FROM keypoints WHERE image_id = ?1",
            id,
            "reading keypoints",
        )?;
        let rows = keypoints.rows() as i64;
        let cols = keypoints.cols() as i64;
        let data = opt_blob(null_if_empty(encode_f32(keypoints.data())));
        let values: [&dyn ToSql; 4] = [&id, &rows, &cols, &data];
        let outcome = if !exists {
            self.check_insertable("keypoints")?;
            self.execute(
                "INSERT INTO keypoints(image_id, rows, cols, data) VALUES(?1, ?2, ?3, ?4)",
                &values,
                "writing keypoints",
            )?;
            WriteOutcome::Inserted
        } else if self.overwrite {
            self.execute(
                "UPDATE keypoints SET rows = ?2, cols = ?3, data = ?4 WHERE image_id = ?1",
                &values,
                "updating keypoints",
            )?;
            WriteOutcome::Replaced
        } else {
            WriteOutcome::Skipped
        };
        Ok(self.count(outcome, || format!("keypoints of image {image_id} exist")))
    }

    /// Writes the descriptors of an image. On a 4.x schema `descriptors.feature_type`
    /// is required; on older schemas it is not stored (they have no such column).
    pub fn write_descriptors(
        &mut self,
        image_id: u32,
        descriptors: &Descriptors,
    ) -> Result<WriteOutcome> {
        self.require_image("descriptors", image_id)?;
        let key = format!("image_id {image_id}");
        let with_type = self.db.schema().descriptor_type;
        let feature_type = match (with_type, descriptors.feature_type) {
            (true, Some(t)) => Value::Integer(t),
            (true, None) => {
                return Err(self.invalid(
                    "descriptors",
                    key,
                    "this 4.x schema needs descriptors.type (feature extractor type)",
                ))
            }
            (false, _) => Value::Null,
        };
        let id = i64::from(image_id);
        let exists = self.db.exists(
            "SELECT 1 FROM descriptors WHERE image_id = ?1",
            id,
            "reading descriptors",
        )?;
        let rows = descriptors.rows() as i64;
        let cols = descriptors.cols() as i64;
        let data = opt_blob(null_if_empty(descriptors.data().to_vec()));
        let values: [&dyn ToSql; 5] = [&id, &rows, &cols, &data, &feature_type];
        let (insert, update) = if with_type {
            (
                "INSERT INTO descriptors(image_id, rows, cols, data, type) \
                 VALUES(?1, ?2, ?3, ?4, ?5)",
                "UPDATE descriptors SET rows = ?2, cols = ?3, data = ?4, type = ?5 \
                 WHERE image_id = ?1",
            )
        } else {
            (
                "INSERT INTO descriptors(image_id, rows, cols, data) VALUES(?1, ?2, ?3, ?4)",
                "UPDATE descriptors SET rows = ?2, cols = ?3, data = ?4 WHERE image_id = ?1",
            )
        };
        let n = if with_type { 5 } else { 4 };
        let outcome = if !exists {
            self.check_insertable("descriptors")?;
            self.execute(insert, &values[..n], "writing descriptors")?;
            WriteOutcome::Inserted
        } else if self.overwrite {
            self.execute(update, &values[..n], "updating descriptors")?;
            WriteOutcome::Replaced
        } else {
            WriteOutcome::Skipped
        };
        Ok(self.count(outcome, || format!("descriptors of image {image_id} exist")))
    }

    // ------------------------------------------------------------------ pairs

    fn check_pair(&self, table: &'static str, image_id1: u32, image_id2: u32) -> Result<()> {
        if image_id1 == image_id2 {
            return Err(self.invalid(
                table,
                format!("images {image_id1}, {image_id2}"),
                "a pair needs two different images",
            ));
        }
        self.require_image(table, image_id1)?;
        self.require_image(table, image_id2)
    }

    /// Writes the raw matches of (image_id1, image_id2): `[index in image1, index in
    /// image2]`. Stored as COLMAP does, columns swapped when image_id1 > image_id2.
    pub fn write_matches(
        &mut self,
        image_id1: u32,
        image_id2: u32,
        matches: &[FeatureMatch],
    ) -> Result<WriteOutcome> {
        self.check_pair("matches", image_id1, image_id2)?;
        let pair_id = pair_id_sql(image_ids_to_pair_id(image_id1, image_id2));
        let exists = self.db.exists(
            "SELECT 1 FROM matches WHERE pair_id = ?1",
            pair_id,
            "reading matches",
        )?;
        let stored: Vec<FeatureMatch> = if should_swap_image_pair(image_id1, image_id2) {
            matches.iter().map(|m| [m[1], m[0]]).collect()
        } else {
            matches.to_vec()
        };
        let rows = stored.len() as i64;
        let cols = 2i64;
        let data = opt_blob(null_if_empty(encode_matches(&stored)));
        let values: [&dyn ToSql; 4] = [&pair_id, &rows, &cols, &data];
        let outcome = if !exists {
            self.check_insertable("matches")?;
            self.execute(
                "INSERT INTO matches(pair_id, rows, cols, data) VALUES(?1, ?2, ?3, ?4)",
                &values,
                "writing matches",
            )?;
            WriteOutcome::Inserted
        } else if self.overwrite {
            self.execute(
                "UPDATE matches SET rows = ?2, cols = ?3, data = ?4 WHERE pair_id = ?1",
                &values,
                "updating matches",
            )?;
            WriteOutcome::Replaced
        } else {
            WriteOutcome::Skipped
        };
        Ok(self.count(outcome, || {
            format!("matches of images {image_id1} and {image_id2} exist")
        }))
    }

    /// Writes the verified geometry of (image_id1, image_id2), inverted first (as
    /// COLMAP 3.8 does) when image_id1 > image_id2.
    ///
    /// Unset F/E/H/pose (`None`) are stored as zeros on 3.x schemas (COLMAP 3.8's
    /// "not estimated") and as NULL on 4.x; with no inliers all five are NULL, as
    /// COLMAP 3.8 writes them. Columns the schema lacks are not written.
    pub fn write_two_view_geometry(
        &mut self,
        image_id1: u32,
        image_id2: u32,
        geometry: &TwoViewGeometry,
    ) -> Result<WriteOutcome> {
        const T: &str = "two_view_geometries";
        self.check_pair(T, image_id1, image_id2)?;
        let pair_id = pair_id_sql(image_ids_to_pair_id(image_id1, image_id2));
        let exists = self.db.exists(
            "SELECT 1 FROM two_view_geometries WHERE pair_id = ?1",
            pair_id,
            "reading two_view_geometries",
        )?;
        let stored = if should_swap_image_pair(image_id1, image_id2) {
            geometry.inverted()
        } else {
            geometry.clone()
        };
        let schema = self.db.schema();
        let null_means_unset = schema.generation == SchemaGeneration::V4;
        let no_inliers = stored.inlier_matches.is_empty();
        let blob_of = |v: Option<&[f64]>, len: usize| -> Value {
            if no_inliers && !null_means_unset {
                return Value::Null;
            }
            match v {
                Some(x) => Value::Blob(encode_f64(x)),
                None if null_means_unset => Value::Null,
                None => Value::Blob(encode_f64(&vec![0.0; len])),
            }
        };
        let pose = stored.cam2_from_cam1;
        let blobs = [
            blob_of(stored.f.as_ref().map(|m| &m[..]), 9),
            blob_of(stored.e.as_ref().map(|m| &m[..]), 9),
            blob_of(stored.h.as_ref().map(|m| &m[..]), 9),
            blob_of(pose.as_ref().map(|p| &p.qvec[..]), 4),
            blob_of(pose.as_ref().map(|p| &p.tvec[..]), 3),
        ];
        let present = schema.geometry_blobs;
        let rows = stored.inlier_matches.len() as i64;
        let cols = 2i64;
        let data = opt_blob(null_if_empty(encode_matches(&stored.inlier_matches)));
        let config = stored.config.id();

        let mut names: Vec<&str> = vec!["pair_id", "rows", "cols", "data", "config"];
        let mut values: Vec<&dyn ToSql> = vec![&pair_id, &rows, &cols, &data, &config];
        for ((name, value), here) in super::schema::GEOMETRY_BLOB_COLUMNS
            .iter()
            .zip(&blobs)
            .zip(present)
        {
            if here {
                names.push(name);
                values.push(value);
            }
        }
        let outcome = if !exists {
            self.check_insertable(T)?;
            let placeholders: Vec<String> = (1..=names.len()).map(|i| format!("?{i}")).collect();
            let sql = format!(
                "INSERT INTO two_view_geometries({}) VALUES({})",
                names.join(", "),
                placeholders.join(", ")
            );
            self.execute(&sql, &values, "writing two_view_geometries")?;
            WriteOutcome::Inserted
        } else if self.overwrite {
            let sets: Vec<String> = names
                .iter()
                .enumerate()
                .skip(1)
                .map(|(i, n)| format!("{n} = ?{}", i + 1))
                .collect();
            let sql = format!(
                "UPDATE two_view_geometries SET {} WHERE pair_id = ?1",
                sets.join(", ")
            );
            self.execute(&sql, &values, "updating two_view_geometries")?;
            WriteOutcome::Replaced
        } else {
            WriteOutcome::Skipped
        };
        Ok(self.count(outcome, || {
            format!("two-view geometry of images {image_id1} and {image_id2} exists")
        }))
    }

    /// Removes the `two_view_geometries` rows of `pairs` (their `matches` rows stay);
    /// returns how many rows went.
    pub fn delete_two_view_geometries(&mut self, pairs: &[(u32, u32)]) -> Result<usize> {
        let mut removed = 0;
        for &(image_id1, image_id2) in pairs {
            let pair_id = pair_id_sql(image_ids_to_pair_id(image_id1, image_id2));
            removed += self.execute(
                "DELETE FROM two_view_geometries WHERE pair_id = ?1",
                &[&pair_id],
                "deleting two_view_geometries",
            )?;
        }
        Ok(removed)
    }
}
