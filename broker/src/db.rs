//! The durable place database: every accepted keyframe's wire bytes and every loop found,
//! in a redb file. A keyframe counts as accepted only once its write transaction has
//! committed with immediate durability; after a crash, reopening repairs the file back to
//! the last commit and the broker rebuilds its in-memory index from it.

use std::path::Path;

use redb::{Database, Durability, ReadableDatabase, ReadableTable, ReadableTableMetadata, TableDefinition};

/// (agent, keyframe sequence number) -> keyframe wire bytes.
const KEYFRAMES: TableDefinition<(u32, u64), &[u8]> = TableDefinition::new("keyframes");
/// Loop number -> loop reply wire bytes.
const LOOPS: TableDefinition<u64, &[u8]> = TableDefinition::new("loops");
/// A stored keyframe at a place already indexed (not indexed itself) -> that place.
const MERGED: TableDefinition<(u32, u64), (u32, u64)> = TableDefinition::new("merged");

/// Why the database failed.
#[derive(Debug, thiserror::Error)]
pub enum DbError {
    /// Opening, reading or committing failed.
    #[error("place database {path}: {source}")]
    Redb {
        /// Database file.
        path: String,
        /// Cause.
        #[source]
        source: redb::Error,
    },
}

/// redb's page cache (bytes).
const CACHE_BYTES: usize = 1 << 20;

/// A stored keyframe: its sender, its number and its wire bytes.
pub type StoredKeyframe = (u32, u64, Vec<u8>);

/// A keyframe merged into an indexed place: (agent, seq) of each.
pub type Merged = ((u32, u64), (u32, u64));

/// The place database.
pub struct PlaceDb {
    db: Database,
    path: String,
}

impl PlaceDb {
    /// Open the database at `path`, creating it (and its tables) if needed.
    pub fn open(path: &Path) -> Result<Self, DbError> {
        let name = path.display().to_string();
        let fail = |e: redb::Error| DbError::Redb { path: name.clone(), source: e };
        // A small page cache: the broker reads back only a query's few candidates, and a
        // cache that grows with the file would grow the broker with it.
        let db = redb::Builder::new().set_cache_size(CACHE_BYTES).create(path).map_err(|e| fail(e.into()))?;
        let me = Self { db, path: name.clone() };
        me.write(|tx| {
            tx.open_table(KEYFRAMES)?;
            tx.open_table(LOOPS)?;
            tx.open_table(MERGED)?;
            Ok(())
        })?;
        Ok(me)
    }

    fn fail(&self, e: impl Into<redb::Error>) -> DbError {
        DbError::Redb { path: self.path.clone(), source: e.into() }
    }

    /// Run `f` in one write transaction committed with immediate durability.
    fn write(&self, f: impl FnOnce(&redb::WriteTransaction) -> Result<(), redb::Error>) -> Result<(), DbError> {
        let mut tx = self.db.begin_write().map_err(|e| self.fail(e))?;
        tx.set_durability(Durability::Immediate).map_err(|e| self.fail(e))?;
        f(&tx).map_err(|e| self.fail(e))?;
        tx.commit().map_err(|e| self.fail(e))
    }

    /// Store keyframes durably in one transaction; when this returns `Ok`, all of them are
    /// on disk. Keyframes already stored are left as they were.
    pub fn insert_keyframes(&self, keyframes: &[(u32, u64, &[u8])]) -> Result<(), DbError> {
        self.write(|tx| {
            let mut t = tx.open_table(KEYFRAMES)?;
            for &(agent, seq, bytes) in keyframes {
                if t.get((agent, seq))?.is_none() {
                    t.insert((agent, seq), bytes)?;
                }
            }
            Ok(())
        })
    }

    /// Store loop replies durably in one transaction, each under its number, and for each
    /// `merged = Some((k, place))` that keyframe `k` is at the indexed place `place`.
    pub fn insert_loops(&self, loops: &[(u64, &[u8], Option<Merged>)]) -> Result<(), DbError> {
        self.write(|tx| {
            let mut t = tx.open_table(LOOPS)?;
            let mut m = tx.open_table(MERGED)?;
            for &(id, reply, merged) in loops {
                t.insert(id, reply)?;
                if let Some((k, place)) = merged {
                    m.insert(k, place)?;
                }
            }
            Ok(())
        })
    }

    /// Every stored keyframe merged into an indexed place.
    pub fn merged(&self) -> Result<std::collections::HashSet<(u32, u64)>, DbError> {
        let tx = self.db.begin_read().map_err(|e| self.fail(e))?;
        let t = tx.open_table(MERGED).map_err(|e| self.fail(e))?;
        let mut out = std::collections::HashSet::new();
        for row in t.iter().map_err(|e| self.fail(e))? {
            out.insert(row.map_err(|e| self.fail(e))?.0.value());
        }
        Ok(out)
    }

    /// Whether keyframe `seq` of `agent` is stored.
    pub fn contains(&self, agent: u32, seq: u64) -> Result<bool, DbError> {
        let tx = self.db.begin_read().map_err(|e| self.fail(e))?;
        let t = tx.open_table(KEYFRAMES).map_err(|e| self.fail(e))?;
        Ok(t.get((agent, seq)).map_err(|e| self.fail(e))?.is_some())
    }

    /// Every stored keyframe, ordered by agent then sequence number.
    pub fn keyframes(&self) -> Result<Vec<StoredKeyframe>, DbError> {
        let tx = self.db.begin_read().map_err(|e| self.fail(e))?;
        let t = tx.open_table(KEYFRAMES).map_err(|e| self.fail(e))?;
        let mut out = Vec::new();
        for row in t.iter().map_err(|e| self.fail(e))? {
            let (k, v) = row.map_err(|e| self.fail(e))?;
            let (agent, seq) = k.value();
            out.push((agent, seq, v.value().to_vec()));
        }
        Ok(out)
    }

    /// The wire bytes of keyframe `seq` of `agent`, if stored.
    pub fn keyframe(&self, agent: u32, seq: u64) -> Result<Option<Vec<u8>>, DbError> {
        let tx = self.db.begin_read().map_err(|e| self.fail(e))?;
        let t = tx.open_table(KEYFRAMES).map_err(|e| self.fail(e))?;
        Ok(t.get((agent, seq)).map_err(|e| self.fail(e))?.map(|v| v.value().to_vec()))
    }

    /// Every stored loop reply, in order.
    pub fn loops(&self) -> Result<Vec<Vec<u8>>, DbError> {
        let tx = self.db.begin_read().map_err(|e| self.fail(e))?;
        let t = tx.open_table(LOOPS).map_err(|e| self.fail(e))?;
        let mut out = Vec::new();
        for row in t.iter().map_err(|e| self.fail(e))? {
            out.push(row.map_err(|e| self.fail(e))?.1.value().to_vec());
        }
        Ok(out)
    }

    /// The number the next loop is stored under (one past the highest stored).
    pub fn next_loop_id(&self) -> Result<u64, DbError> {
        let tx = self.db.begin_read().map_err(|e| self.fail(e))?;
        let t = tx.open_table(LOOPS).map_err(|e| self.fail(e))?;
        Ok(t.last().map_err(|e| self.fail(e))?.map_or(0, |(k, _)| k.value() + 1))
    }

    /// Number of stored keyframes.
    pub fn keyframe_count(&self) -> Result<u64, DbError> {
        let tx = self.db.begin_read().map_err(|e| self.fail(e))?;
        tx.open_table(KEYFRAMES).map_err(|e| self.fail(e))?.len().map_err(|e| self.fail(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Stored keyframes and loops survive closing and reopening the file, in order, and a
    /// keyframe stored twice keeps its first bytes.
    #[test]
    fn keyframes_and_loops_survive_a_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("places.redb");
        {
            let db = PlaceDb::open(&path).unwrap();
            db.insert_keyframes(&[(2, 5, b"b5"), (1, 9, b"a9"), (1, 3, b"a3")]).unwrap();
            db.insert_keyframes(&[(1, 3, b"changed")]).unwrap();
            db.insert_loops(&[(0, b"loop0", Some(((2, 5), (1, 3))))]).unwrap();
            db.insert_loops(&[(1, b"loop1", None), (2, b"loop2", Some(((2, 6), (1, 3))))]).unwrap();
        }
        let db = PlaceDb::open(&path).unwrap();
        assert_eq!(db.keyframe_count().unwrap(), 3);
        let got = db.keyframes().unwrap();
        let ids: Vec<(u32, u64)> = got.iter().map(|k| (k.0, k.1)).collect();
        assert_eq!(ids, vec![(1, 3), (1, 9), (2, 5)]);
        assert_eq!(got[0].2, b"a3");
        assert_eq!(db.keyframe(2, 5).unwrap().as_deref(), Some(&b"b5"[..]));
        assert_eq!(db.keyframe(2, 6).unwrap(), None);
        assert_eq!(db.loops().unwrap(), vec![b"loop0".to_vec(), b"loop1".to_vec(), b"loop2".to_vec()]);
        assert_eq!(db.next_loop_id().unwrap(), 3);
        assert_eq!(db.merged().unwrap(), [(2, 5), (2, 6)].into());
        assert!(db.contains(1, 9).unwrap() && !db.contains(1, 10).unwrap());
    }

    /// A file that is not a database is refused with an error naming the file.
    #[test]
    fn garbage_file_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("not-a-db.redb");
        std::fs::write(&path, vec![0x5a; 10_000]).unwrap();
        let err = PlaceDb::open(&path).err().expect("garbage is refused").to_string();
        assert!(err.contains("not-a-db.redb"), "{err}");
    }
}
