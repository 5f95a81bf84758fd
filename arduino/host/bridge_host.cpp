// The bridge firmware's protocol core running on a Linux host: the same bridge_core.cpp as on
// the Uno, between a pty it creates for the host side (its path printed on stdout) and a serial
// device given on the command line for the servo side (e.g. the simulated DRS-0101's pty).
// Usage: bridge_host SERVO_DEVICE   (exits when stdin closes or on SIGTERM)
#include <fcntl.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "bridge_core.h"

namespace {

class FdLink : public bridge::ByteLink {
 public:
  explicit FdLink(int fd) : fd_(fd) {}
  int available() override {
    fill();
    return static_cast<int>(len_ - pos_);
  }
  int read() override {
    fill();
    return pos_ < len_ ? buf_[pos_++] : -1;
  }
  void write(const uint8_t* data, size_t n) override {
    while (n > 0) {
      ssize_t done = ::write(fd_, data, n);
      if (done <= 0) return;
      data += done;
      n -= static_cast<size_t>(done);
    }
  }

 private:
  void fill() {
    if (pos_ < len_) return;
    ssize_t got = ::read(fd_, buf_, sizeof buf_);
    pos_ = 0;
    len_ = got > 0 ? static_cast<size_t>(got) : 0;
  }
  int fd_;
  uint8_t buf_[256];
  size_t pos_ = 0, len_ = 0;
};

uint32_t now_ms() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<uint32_t>(ts.tv_sec * 1000u + ts.tv_nsec / 1000000u);
}

void make_raw(int fd) {
  termios tio;
  if (tcgetattr(fd, &tio) == 0) {
    cfmakeraw(&tio);
    tcsetattr(fd, TCSANOW, &tio);
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    fprintf(stderr, "usage: %s SERVO_DEVICE\n", argv[0]);
    return 2;
  }
  int servo_fd = open(argv[1], O_RDWR | O_NOCTTY | O_NONBLOCK);
  int host_fd = posix_openpt(O_RDWR | O_NOCTTY);
  if (servo_fd < 0 || host_fd < 0 || grantpt(host_fd) || unlockpt(host_fd)) {
    perror("bridge_host");
    return 1;
  }
  fcntl(host_fd, F_SETFL, O_NONBLOCK);
  make_raw(servo_fd);
  const char* host_name = ptsname(host_fd);
  int keep_slave = open(host_name, O_RDWR | O_NOCTTY);  // the pty stays up between client opens
  make_raw(keep_slave);
  make_raw(host_fd);
  printf("%s\n", host_name);
  fflush(stdout);
  FdLink host(host_fd), servo(servo_fd);
  bridge::Bridge bridge(host, servo);
  pollfd fds[3] = {{host_fd, POLLIN, 0}, {servo_fd, POLLIN, 0}, {STDIN_FILENO, POLLIN, 0}};
  for (;;) {
    poll(fds, 3, bridge.waiting() ? 1 : 20);
    if (fds[2].revents & (POLLIN | POLLHUP)) {
      char c;
      if (::read(STDIN_FILENO, &c, 1) <= 0) break;  // parent gone
    }
    bridge.poll(now_ms());
  }
  close(keep_slave);
  return 0;
}
