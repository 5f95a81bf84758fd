// The simulated DRS-0101 of the simavr build; see sim_servo.h.
#include "sim_servo.h"

namespace bridge {
namespace {
const uint16_t MIN_POSITION = 21, MAX_POSITION = 1002;
const uint32_t COUNTS_PER_S = 1108;  // ≈ 360 °/s at 0.325 ° per count
const uint8_t TORQUE_ON = 0x60, RAM_TORQUE = 52, RAM_STATUS_ERROR = 48, RAM_ACK = 1;

void checksums(const uint8_t* packet, uint8_t size, uint8_t* cs1, uint8_t* cs2) {
  uint8_t cs = packet[2] ^ packet[3] ^ packet[4];
  for (uint8_t i = 7; i < size; ++i) cs ^= packet[i];
  *cs1 = cs & 0xFE;
  *cs2 = static_cast<uint8_t>(~*cs1) & 0xFE;
}
}  // namespace

uint16_t SimServo::position() const {
  uint32_t now = clock_();
  if (static_cast<int32_t>(now - end_ms_) >= 0) return static_cast<uint16_t>(goal_);
  int32_t span = static_cast<int32_t>(end_ms_ - start_ms_);
  int32_t done = static_cast<int32_t>(now - start_ms_);
  return static_cast<uint16_t>(from_ + (goal_ - from_) * done / span);
}

bool SimServo::moving() const { return static_cast<int32_t>(clock_() - end_ms_) < 0; }

uint8_t SimServo::detail() const {
  uint8_t d = 0;
  if (moving()) d |= 0x01;
  else if (torque_ == TORQUE_ON) d |= 0x02;
  if (torque_ == TORQUE_ON) d |= 0x40;
  return d;
}

void SimServo::write(const uint8_t* data, size_t n) {
  if (n < 7 || data[0] != 0xFF || data[1] != 0xFF || data[2] != n) return;
  uint8_t cs1, cs2;
  checksums(data, static_cast<uint8_t>(n), &cs1, &cs2);
  if (cs1 != data[5] || cs2 != data[6]) {
    status_error_ |= 0x08;
    return;
  }
  if (data[3] != id_ && data[3] != 0xFE) return;
  handle(data[4], data + 7, static_cast<uint8_t>(n - 7));
}

uint8_t SimServo::eep_byte(uint8_t address) const {
  switch (address) {
    case 0: case 1: return 0x01;                       // model DRS-0101
    case 6: return id_;
    case 7: return ack_policy_;
    case 26: return MIN_POSITION & 0xFF;
    case 27: return MIN_POSITION >> 8;
    case 28: return MAX_POSITION & 0xFF;
    case 29: return MAX_POSITION >> 8;
    default: return 0;
  }
}

uint8_t SimServo::ram_byte(uint8_t address) const {
  uint16_t here = position();
  switch (address) {
    case 0: return id_;
    case 1: return ack_policy_;
    case 20: return MIN_POSITION & 0xFF;
    case 21: return MIN_POSITION >> 8;
    case 22: return MAX_POSITION & 0xFF;
    case 23: return MAX_POSITION >> 8;
    case 48: return status_error_;
    case 49: return detail();
    case 52: return torque_;
    case 58: case 60: return here & 0xFF;
    case 59: case 61: return here >> 8;
    case 68: return goal_ & 0xFF;
    case 69: return static_cast<uint8_t>(goal_ >> 8);
    default: return 0;
  }
}

void SimServo::handle(uint8_t cmd, const uint8_t* data, uint8_t n) {
  uint8_t payload[2 + 16] = {0};
  if ((cmd == 0x02 || cmd == 0x04) && n == 2 && data[1] <= 16) {  // EEP_READ, RAM_READ
    payload[0] = data[0];
    payload[1] = data[1];
    for (uint8_t i = 0; i < data[1]; ++i)
      payload[2 + i] = cmd == 0x02 ? eep_byte(data[0] + i) : ram_byte(data[0] + i);
    send(cmd, payload, 2 + data[1]);
  } else if (cmd == 0x07) {  // STAT
    send(cmd, payload, 0);
  } else if (cmd == 0x03 && n >= 3) {  // RAM_WRITE
    for (uint8_t i = 0; i < data[1] && 2 + i < n; ++i) {
      uint8_t address = data[0] + i, value = data[2 + i];
      if (address == RAM_TORQUE) {
        if (value == TORQUE_ON && (status_error_ & 0x35)) continue;
        if (value != TORQUE_ON) { from_ = goal_ = position(); end_ms_ = start_ms_ = clock_(); }
        torque_ = value;
      } else if (address == RAM_STATUS_ERROR) {
        status_error_ = value;
      } else if (address == RAM_ACK) {
        ack_policy_ = value;
      }
    }
    if (ack_policy_ == 2) send(cmd, payload, 0);
  } else if (cmd == 0x06 && n >= 5) {  // S_JOG: playtime, pos LSB, MSB, SET, id
    if (data[4] == id_) start_move(data[1] | (data[2] & 0x7F) << 8, data[0], data[3]);
    if (ack_policy_ == 2) send(cmd, payload, 0);
  } else if (cmd == 0x05 && n >= 5) {  // I_JOG: pos LSB, MSB, SET, id, playtime
    if (data[3] == id_) start_move(data[0] | (data[1] & 0x7F) << 8, data[4], data[2]);
    if (ack_policy_ == 2) send(cmd, payload, 0);
  } else if (cmd == 0x09) {  // REBOOT
    torque_ = 0;
    status_error_ = 0;
  } else {
    status_error_ |= 0x08;
  }
}

void SimServo::start_move(uint16_t goal, uint8_t playtime, uint8_t set_flags) {
  if (goal < MIN_POSITION || goal > MAX_POSITION) {
    status_error_ |= 0x02;
    return;
  }
  if (torque_ != TORQUE_ON || (set_flags & 0x23)) return;  // torque off, or stop/continuous/invalid
  int32_t here = position();
  uint32_t distance = static_cast<uint32_t>(goal > here ? goal - here : here - goal);
  uint32_t by_speed = distance * 1000u / COUNTS_PER_S;
  uint32_t by_playtime = playtime * 112u / 10u;
  from_ = here;
  goal_ = goal;
  start_ms_ = clock_();
  end_ms_ = start_ms_ + (by_speed > by_playtime ? by_speed : by_playtime);
}

void SimServo::send(uint8_t cmd, const uint8_t* payload, uint8_t n) {
  uint8_t size = static_cast<uint8_t>(9 + n);
  out_[0] = out_[1] = 0xFF;
  out_[2] = size;
  out_[3] = id_;
  out_[4] = static_cast<uint8_t>(cmd + 0x40);
  for (uint8_t i = 0; i < n; ++i) out_[7 + i] = payload[i];
  out_[7 + n] = status_error_;
  out_[8 + n] = detail();
  checksums(out_, size, &out_[5], &out_[6]);
  out_len_ = size;
  out_pos_ = 0;
}

}  // namespace bridge
