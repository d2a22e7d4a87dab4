//! Reading a bag from start to end without holding it in memory: the MCAP records streamed
//! through `mcap`'s sans-io reader (chunks decompressed and their CRCs checked before any
//! of their messages is given out), messages handed out with their channel.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::sync::Arc;

use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::Serialize;

use super::BagError;

/// Largest record read (bytes): a chunk or message longer than this is refused.
pub const MAX_RECORD_BYTES: usize = 512 << 20;

/// A channel of the bag: its topic, schema and message encoding.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct ChannelInfo {
    /// Channel id in the file.
    pub id: u16,
    /// Topic name.
    pub topic: String,
    /// Schema name (`sensor_msgs/msg/PointCloud2`), empty without a schema.
    pub schema: String,
    /// Schema encoding (`ros2msg`).
    pub schema_encoding: String,
    /// Message encoding (`cdr`).
    pub message_encoding: String,
}

/// One message, with its channel.
#[derive(Clone, Debug)]
pub struct BagMessage {
    /// The channel it was published on.
    pub channel: Arc<ChannelInfo>,
    /// Log time (nanoseconds).
    pub log_time: u64,
    /// The serialised message.
    pub data: Vec<u8>,
}

/// Streams the messages of a bag in file order.
pub struct BagReader<R> {
    source: R,
    name: String,
    reader: LinearReader,
    schemas: HashMap<u16, (String, String)>,
    channels: HashMap<u16, Arc<ChannelInfo>>,
    done: bool,
}

impl<R> std::fmt::Debug for BagReader<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagReader").field("name", &self.name).field("channels", &self.channels.len()).finish()
    }
}

impl<R: Read> BagReader<R> {
    /// Read the bag from `source`; `name` (its path) names it in errors.
    pub fn new(source: R, name: &str) -> Self {
        let options =
            LinearReaderOptions::default().with_prevalidate_chunk_crcs(true).with_record_length_limit(MAX_RECORD_BYTES);
        Self {
            source,
            name: name.to_string(),
            reader: LinearReader::new_with_options(options),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            done: false,
        }
    }

    fn error(&self, message: String) -> BagError {
        BagError::Malformed { path: self.name.clone(), message }
    }

    /// The next message, `None` at the end of the bag. After an error (a truncated file,
    /// a chunk with a bad CRC, a record that does not parse) the reader stops: the messages
    /// before it were given out whole and stay valid.
    pub fn next_message(&mut self) -> Option<Result<BagMessage, BagError>> {
        while !self.done {
            match self.step() {
                Ok(Some(m)) => return Some(Ok(m)),
                Ok(None) => {}
                Err(e) => {
                    self.done = true;
                    return Some(Err(e));
                }
            }
        }
        None
    }

    /// One event of the reader: a message, nothing yet, or an error.
    fn step(&mut self) -> Result<Option<BagMessage>, BagError> {
        let event = match self.reader.next_event() {
            None => {
                self.done = true;
                return Ok(None);
            }
            Some(Err(e)) => return Err(self.error(e.to_string())),
            Some(Ok(e)) => e,
        };
        let (opcode, data) = match event {
            LinearReadEvent::ReadRequest(n) => {
                let buf = self.reader.insert(n);
                let read = self.source.read(buf).map_err(|e| BagError::Io { path: self.name.clone(), source: e })?;
                self.reader.notify_read(read);
                return Ok(None);
            }
            LinearReadEvent::Record { opcode, data } => (opcode, data),
        };
        let record = mcap::parse_record(opcode, data);
        let record = record.map_err(|e| BagError::Malformed { path: self.name.clone(), message: e.to_string() })?;
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, (header.name, header.encoding));
            }
            Record::Channel(c) => {
                let (schema, schema_encoding) = self.schemas.get(&c.schema_id).cloned().unwrap_or_default();
                let info = ChannelInfo {
                    id: c.id,
                    topic: c.topic,
                    schema,
                    schema_encoding,
                    message_encoding: c.message_encoding,
                };
                self.channels.insert(c.id, Arc::new(info));
            }
            Record::Message { header, data } => {
                let Some(channel) = self.channels.get(&header.channel_id).cloned() else {
                    return Err(
                        self.error(format!("a message on channel {} before its channel record", header.channel_id))
                    );
                };
                return Ok(Some(BagMessage { channel, log_time: header.log_time, data: data.into_owned() }));
            }
            _ => {}
        }
        Ok(None)
    }
}

impl<R: Read> Iterator for BagReader<R> {
    type Item = Result<BagMessage, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.next_message()
    }
}

/// What one topic holds.
#[derive(Clone, Debug, Serialize)]
pub struct TopicSummary {
    /// The channel.
    #[serde(flatten)]
    pub channel: ChannelInfo,
    /// Messages on it.
    pub messages: u64,
    /// First and last log time (nanoseconds).
    pub first_ns: u64,
    /// Last log time.
    pub last_ns: u64,
}

impl TopicSummary {
    /// Messages per second between the first and the last (none with fewer than two).
    pub fn rate_hz(&self) -> Option<f64> {
        (self.messages > 1 && self.last_ns > self.first_ns)
            .then(|| (self.messages - 1) as f64 / ((self.last_ns - self.first_ns) as f64 * 1e-9))
    }
}

/// Every topic of a bag with its counts, by one pass over it; the error that stopped the
/// pass, if one did (the counts are those before it).
pub fn summarise<R: Read>(reader: BagReader<R>) -> (Vec<TopicSummary>, Option<BagError>) {
    let mut topics: BTreeMap<u16, TopicSummary> = BTreeMap::new();
    for m in reader {
        let m = match m {
            Ok(m) => m,
            Err(e) => return (topics.into_values().collect(), Some(e)),
        };
        let t = topics.entry(m.channel.id).or_insert_with(|| TopicSummary {
            channel: (*m.channel).clone(),
            messages: 0,
            first_ns: m.log_time,
            last_ns: m.log_time,
        });
        t.messages += 1;
        t.first_ns = t.first_ns.min(m.log_time);
        t.last_ns = t.last_ns.max(m.log_time);
    }
    (topics.into_values().collect(), None)
}
