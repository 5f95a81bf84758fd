// A small simulated DRS-0101 behind a ByteLink, for running the real firmware under simavr where
// SoftwareSerial's pins have no simulated wire. It answers STAT, EEP/RAM reads and writes and
// jogs with the real packet format, moves at a finite speed, and follows the factory ACK policy
// (replies to READ and STAT only). Plain C++, also tested on the host.
#pragma once
#include <stddef.h>
#include <stdint.h>

#include "bridge_core.h"

namespace bridge {

class SimServo : public ByteLink {
 public:
  typedef uint32_t (*Clock)();
  explicit SimServo(Clock clock, uint8_t id = 0xFD) : clock_(clock), id_(id) {}
  int available() override { return out_len_ - out_pos_; }
  int read() override { return out_pos_ < out_len_ ? out_[out_pos_++] : -1; }
  void write(const uint8_t* data, size_t n) override;
  uint16_t position() const;  // counts, now
  bool moving() const;

 private:
  void handle(uint8_t cmd, const uint8_t* data, uint8_t n);
  void start_move(uint16_t goal, uint8_t playtime, uint8_t set_flags);
  void send(uint8_t cmd, const uint8_t* payload, uint8_t n);
  uint8_t detail() const;
  uint8_t ram_byte(uint8_t address) const;
  uint8_t eep_byte(uint8_t address) const;

  Clock clock_;
  uint8_t id_;
  uint8_t torque_ = 0;
  uint8_t status_error_ = 0;
  uint8_t ack_policy_ = 1;
  int32_t from_ = 512, goal_ = 512;
  uint32_t start_ms_ = 0, end_ms_ = 0;
  uint8_t out_[MAX_PAYLOAD];
  uint8_t out_len_ = 0, out_pos_ = 0;
};

}  // namespace bridge
