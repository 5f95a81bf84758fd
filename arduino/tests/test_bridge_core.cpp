// Host unit tests of the bridge firmware's protocol logic (g++, no Arduino): the shared test
// vectors from bridge.toml, framing errors, and the request loop against a scripted servo.
#define BRIDGE_TEST_VECTORS
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "bridge_core.h"
#include "sim_servo.h"

using namespace bridge;

static int failures = 0;
#define CHECK(cond)                                                         \
  do {                                                                      \
    if (!(cond)) {                                                          \
      std::fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); \
      ++failures;                                                           \
    }                                                                       \
  } while (0)

typedef std::vector<uint8_t> Bytes;

// A link whose incoming bytes the test supplies and whose outgoing bytes it inspects.
class BufferLink : public ByteLink {
 public:
  Bytes in, out;
  size_t pos = 0;
  int available() override { return static_cast<int>(in.size() - pos); }
  int read() override { return pos < in.size() ? in[pos++] : -1; }
  void write(const uint8_t* data, size_t n) override { out.insert(out.end(), data, data + n); }
  void push(const Bytes& b) { in.insert(in.end(), b.begin(), b.end()); }
};

static Bytes frame(uint8_t seq, uint8_t type, const Bytes& payload) {
  uint8_t buf[FRAME_MAX];
  size_t n = encode_frame(seq, type, payload.data(), static_cast<uint8_t>(payload.size()), buf);
  return Bytes(buf, buf + n);
}

static const Vector& vector_named(const char* name) {
  for (unsigned i = 0; i < VECTOR_COUNT; ++i)
    if (std::strcmp(VECTORS[i].name, name) == 0) return VECTORS[i];
  std::fprintf(stderr, "no vector %s\n", name);
  std::abort();
}

static Bytes vector_frame(const char* name) {
  const Vector& v = vector_named(name);
  return Bytes(v.frame, v.frame + v.frame_len);
}

static Bytes vector_payload(const char* name) {
  const Vector& v = vector_named(name);
  return Bytes(v.payload, v.payload + v.payload_len);
}

static void test_crc_check_value() {
  const uint8_t text[] = "123456789";
  CHECK(crc16(text, 9) == 0x29B1);
}

static void test_vectors_encode_and_decode() {
  for (unsigned i = 0; i < VECTOR_COUNT; ++i) {
    const Vector& v = VECTORS[i];
    uint8_t buf[FRAME_MAX];
    size_t n = encode_frame(v.seq, v.type, v.payload, v.payload_len, buf);
    CHECK(n == v.frame_len && std::memcmp(buf, v.frame, n) == 0);
    FrameDecoder decoder;
    FrameDecoder::Result last = FrameDecoder::NONE;
    for (unsigned j = 0; j < v.frame_len; ++j) last = decoder.feed(v.frame[j], 0);
    CHECK(last == FrameDecoder::FRAME);
    CHECK(decoder.frame().seq == v.seq && decoder.frame().type == v.type);
    CHECK(decoder.frame().len == v.payload_len && std::memcmp(decoder.frame().payload, v.payload, v.payload_len) == 0);
  }
}

static void test_corrupt_frame_is_bad_crc_and_the_next_decodes() {
  Bytes bad = vector_frame("read_position");
  bad[9] ^= 0x01;
  FrameDecoder decoder;
  int crc_errors = 0, frames = 0;
  Bytes stream = bad;
  Bytes good = vector_frame("hello");
  stream.insert(stream.end(), {0x00, 0xA5, 0x13});
  stream.insert(stream.end(), good.begin(), good.end());
  for (uint8_t b : stream) {
    FrameDecoder::Result r = decoder.feed(b, 0);
    crc_errors += r == FrameDecoder::BAD_CRC;
    frames += r == FrameDecoder::FRAME;
  }
  CHECK(crc_errors == 1 && frames == 1 && decoder.frame().type == TYPE_HELLO);
}

static void test_a_pause_inside_a_frame_drops_it() {
  Bytes f = vector_frame("hello");
  FrameDecoder decoder;
  FrameDecoder::Result r = FrameDecoder::NONE;
  for (size_t i = 0; i < f.size(); ++i) r = decoder.feed(f[i], i < 4 ? 0 : 1000);
  CHECK(r != FrameDecoder::FRAME);
  for (uint8_t b : f) r = decoder.feed(b, 2000);
  CHECK(r == FrameDecoder::FRAME);
}

static void test_hello_answers_the_vector_and_wrong_version_is_refused() {
  BufferLink host, servo;
  Bridge bridge(host, servo);
  host.push(vector_frame("hello"));
  bridge.poll(0);
  CHECK(host.out == vector_frame("hello_reply"));
  host.out.clear();
  host.push(frame(1, TYPE_HELLO, {VERSION + 1}));
  bridge.poll(1);
  CHECK(host.out == frame(1, TYPE_ERROR, {ERR_VERSION_MISMATCH, VERSION}));
}

static void test_servo_read_is_forwarded_and_its_reply_returned() {
  BufferLink host, servo;
  Bridge bridge(host, servo);
  host.push(vector_frame("read_position"));
  bridge.poll(0);
  Bytes request = vector_payload("read_position");
  CHECK(servo.out == Bytes(request.begin() + 3, request.end()));
  CHECK(host.out.empty() && bridge.waiting());
  Bytes answer = vector_payload("position_reply");
  servo.push(Bytes(answer.begin(), answer.begin() + 5));
  bridge.poll(3);
  CHECK(host.out.empty());
  servo.push(Bytes(answer.begin() + 5, answer.end()));
  bridge.poll(4);
  CHECK(host.out == vector_frame("position_reply"));
}

static void test_write_without_reply_is_acknowledged_at_once() {
  BufferLink host, servo;
  Bridge bridge(host, servo);
  host.push(vector_frame("torque_on_no_reply"));
  bridge.poll(0);
  CHECK(host.out == frame(7, TYPE_SERVO_REPLY, {}));
  CHECK(servo.out.size() == 10 && servo.out[4] == 0x03);
}

static void test_silent_servo_times_out_with_the_vector() {
  BufferLink host, servo;
  Bridge bridge(host, servo);
  host.push(frame(9, TYPE_SERVO, {0x32, 0x00, 0x01, 0xFF, 0xFF, 0x09, 0xFD, 0x04, 0xC8, 0x36, 0x3A, 0x02}));
  bridge.poll(100);
  bridge.poll(149);
  CHECK(host.out.empty());
  bridge.poll(150);
  CHECK(host.out == vector_frame("servo_timeout"));
}

static void test_retransmission_is_answered_from_cache_not_redone() {
  BufferLink host, servo;
  Bridge bridge(host, servo);
  host.push(vector_frame("torque_on_no_reply"));
  bridge.poll(0);
  host.push(vector_frame("torque_on_no_reply"));
  bridge.poll(1);
  CHECK(servo.out.size() == 10);  // sent to the servo once
  CHECK(host.out.size() == 2 * frame(7, TYPE_SERVO_REPLY, {}).size());
}

static void test_errors_for_unknown_type_busy_and_short_payload() {
  BufferLink host, servo;
  Bridge bridge(host, servo);
  host.push(frame(3, 0x42, {}));
  bridge.poll(0);
  CHECK(host.out == frame(3, TYPE_ERROR, {ERR_UNKNOWN_TYPE, 0x42}));
  host.out.clear();
  host.push(frame(4, TYPE_SERVO, {0x10, 0x00, 0x01}));
  bridge.poll(0);
  CHECK(host.out == frame(4, TYPE_ERROR, {ERR_BAD_PAYLOAD, 3}));
  host.out.clear();
  host.push(vector_frame("read_position"));
  host.push(frame(5, TYPE_PING, {1, 2}));
  bridge.poll(0);
  CHECK(host.out == frame(5, TYPE_ERROR, {ERR_BUSY, 8}));
}

static uint32_t fake_now = 0;
static uint32_t fake_clock() { return fake_now; }

static void test_sim_servo_moves_over_time_and_reports_in_position() {
  SimServo sim(fake_clock);
  BufferLink host;
  Bridge bridge(host, sim);
  // torque on, then S_JOG to 0x21F (playtime 0)
  host.push(vector_frame("torque_on_no_reply"));
  bridge.poll(0);
  const Bytes jog = {0x32, 0x00, 0x00, 0xFF, 0xFF, 0x0C, 0xFD, 0x06, 0x00, 0x00, 0x00, 0x1F, 0x02, 0x04, 0xFD};
  Bytes jog_fixed = jog;  // fill in the HerkuleX checksums
  uint8_t cs = jog_fixed[5] ^ jog_fixed[6] ^ jog_fixed[7];
  for (size_t i = 10; i < jog_fixed.size(); ++i) cs ^= jog_fixed[i];
  jog_fixed[8] = cs & 0xFE;
  jog_fixed[9] = static_cast<uint8_t>(~jog_fixed[8]) & 0xFE;
  host.push(frame(2, TYPE_SERVO, jog_fixed));
  bridge.poll(0);
  CHECK(sim.moving());
  fake_now = 20;
  CHECK(sim.position() > 512 && sim.position() < 0x21F);
  fake_now = 1000;
  CHECK(!sim.moving() && sim.position() == 0x21F);
  host.out.clear();
  host.push(vector_frame("read_position"));
  bridge.poll(1000);
  bridge.poll(1000);
  // The manual's reply carries 0x62 in the high byte, of which only the low 2 bits count.
  Bytes expected = vector_frame("position_reply");
  CHECK(host.out.size() == expected.size());
  CHECK(host.out[5 + 9] == 0x1F && (host.out[5 + 10] & 0x03) == 0x02 && host.out[5 + 12] == 0x42);
}

int main() {
  test_crc_check_value();
  test_vectors_encode_and_decode();
  test_corrupt_frame_is_bad_crc_and_the_next_decodes();
  test_a_pause_inside_a_frame_drops_it();
  test_hello_answers_the_vector_and_wrong_version_is_refused();
  test_servo_read_is_forwarded_and_its_reply_returned();
  test_write_without_reply_is_acknowledged_at_once();
  test_silent_servo_times_out_with_the_vector();
  test_retransmission_is_answered_from_cache_not_redone();
  test_errors_for_unknown_type_busy_and_short_payload();
  test_sim_servo_moves_over_time_and_reports_in_position();
  if (failures) {
    std::fprintf(stderr, "%d check(s) failed\n", failures);
    return 1;
  }
  std::printf("bridge core: all host tests passed\n");
  return 0;
}
