// dnacd's software-in-the-loop board for ROSflight; see sil_board.h.
#include "sil_board.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <termios.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <stdexcept>

namespace dnac_sil
{
namespace
{
constexpr uint8_t MAVLINK1_STX = 0xFE;
constexpr size_t MAVLINK1_OVERHEAD = 8; // stx, len, seq, sys, comp, msgid + crc16

uint64_t period_us(float rate_hz) { return rate_hz > 0 ? static_cast<uint64_t>(std::llround(1e6 / rate_hz)) : 0; }

// True when a sensor of the given period is due at tick_us; advances next_us.
bool due(uint64_t & next_us, uint64_t tick_us, uint64_t period)
{
  if (period == 0 || tick_us < next_us) { return false; }
  next_us += period;
  if (next_us <= tick_us) { next_us = tick_us + period; } // after a jump, do not burst
  return true;
}

void set_nonblocking(int fd) { fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) | O_NONBLOCK); }

int bind_udp(int port, int & bound_port)
{
  int fd = socket(AF_INET, SOCK_DGRAM, 0);
  if (fd < 0) { throw std::runtime_error(std::string("socket: ") + strerror(errno)); }
  // A lockstep relay delivers bursts (the companion's answers queued during
  // sim_link's jig arrive at once at the release): the default receive buffer
  // (~200 small datagrams) dropped part of them. 4 MB, like sim_link's own
  // sockets (the kernel caps it at net.core.rmem_max).
  int rcvbuf = 1 << 22;
  setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof(rcvbuf));
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = htons(static_cast<uint16_t>(port));
  if (bind(fd, reinterpret_cast<sockaddr *>(&addr), sizeof(addr)) != 0) {
    throw std::runtime_error("bind udp 127.0.0.1:" + std::to_string(port) + ": " + strerror(errno));
  }
  socklen_t len = sizeof(addr);
  getsockname(fd, reinterpret_cast<sockaddr *>(&addr), &len);
  bound_port = ntohs(addr.sin_port);
  set_nonblocking(fd);
  return fd;
}
} // namespace

void FrameSplitter::feed(const uint8_t * data, size_t len, std::deque<uint8_t> & out)
{
  buf_.insert(buf_.end(), data, data + len);
  size_t pos = 0;
  while (pos < buf_.size()) {
    if (buf_[pos] != MAVLINK1_STX) { // resynchronise on the next start byte
      pos++;
      continue;
    }
    if (buf_.size() - pos < 2) { break; }
    const size_t frame_len = buf_[pos + 1] + MAVLINK1_OVERHEAD;
    if (buf_.size() - pos < frame_len) { break; }
    out.insert(out.end(), buf_.begin() + pos, buf_.begin() + pos + frame_len);
    pos += frame_len;
  }
  buf_.erase(buf_.begin(), buf_.begin() + pos);
}

SilBoard::SilBoard(const Options & opt)
    : opt_(opt)
{}

SilBoard::~SilBoard()
{
  for (int fd : {udp_fd_, pty_master_, pty_slave_, sim_fd_}) {
    if (fd >= 0) { close(fd); }
  }
  if (!opt_.sim_socket_path.empty()) { unlink(opt_.sim_socket_path.c_str()); }
}

void SilBoard::init_board()
{
  if (opt_.mavlink_udp_port >= 0) { udp_fd_ = bind_udp(opt_.mavlink_udp_port, udp_port_); }

  if (opt_.pty) {
    pty_master_ = posix_openpt(O_RDWR | O_NOCTTY);
    if (pty_master_ < 0 || grantpt(pty_master_) != 0 || unlockpt(pty_master_) != 0) {
      throw std::runtime_error(std::string("posix_openpt: ") + strerror(errno));
    }
    pty_path_ = ptsname(pty_master_);
    pty_slave_ = open(pty_path_.c_str(), O_RDWR | O_NOCTTY);
    termios tio{};
    if (pty_slave_ >= 0 && tcgetattr(pty_slave_, &tio) == 0) {
      cfmakeraw(&tio); // a serial line: no echo, no line editing
      tcsetattr(pty_slave_, TCSANOW, &tio);
    }
    set_nonblocking(pty_master_);
  }

  if (!opt_.sim_socket_path.empty()) {
    sim_fd_ = socket(AF_UNIX, SOCK_DGRAM, 0);
    sockaddr_un addr{};
    addr.sun_family = AF_UNIX;
    std::strncpy(addr.sun_path, opt_.sim_socket_path.c_str(), sizeof(addr.sun_path) - 1);
    unlink(addr.sun_path);
    if (sim_fd_ < 0 || bind(sim_fd_, reinterpret_cast<sockaddr *>(&addr), sizeof(addr)) != 0) {
      throw std::runtime_error("bind unix " + opt_.sim_socket_path + ": " + strerror(errno));
    }
  } else {
    sim_fd_ = bind_udp(opt_.sim_udp_port, sim_port_);
  }

  if (!opt_.eeprom_path.empty()) {
    std::ifstream in(opt_.eeprom_path, std::ios::binary);
    if (in) { memory_.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()); }
  }
}

void SilBoard::board_reset(bool bootloader)
{
  // A SIL process cannot reboot its firmware object in place; sim_link restarts
  // the process if it needs a reboot. Reported, otherwise ignored.
  std::printf("ROSFLIGHT_SIL RESET_REQUESTED %s\n", bootloader ? "bootloader" : "reboot");
  std::fflush(stdout);
}

uint16_t SilBoard::sensors_init_message(char * message, uint16_t size, uint16_t)
{
  if (size > 0) { message[0] = '\0'; }
  return 0;
}

// ---------------------------------------------------------------- MAVLink link

void SilBoard::pump_mavlink_udp()
{
  if (udp_fd_ < 0) { return; }
  uint8_t buf[65536];
  while (true) {
    sockaddr_in from{};
    socklen_t from_len = sizeof(from);
    ssize_t n = recvfrom(udp_fd_, buf, sizeof(buf), 0, reinterpret_cast<sockaddr *>(&from), &from_len);
    if (n < 0) { break; }
    const uint64_t key = (static_cast<uint64_t>(from.sin_addr.s_addr) << 16) | from.sin_port;
    auto it = peers_.find(key);
    if (it == peers_.end()) {
      it = peers_.emplace(key, Peer{from, {}, {}}).first;
      char ip[INET_ADDRSTRLEN];
      inet_ntop(AF_INET, &from.sin_addr, ip, sizeof(ip));
      std::printf("ROSFLIGHT_SIL PEER udp %s:%d\n", ip, ntohs(from.sin_port));
      std::fflush(stdout);
    }
    it->second.last_seen = std::chrono::steady_clock::now();
    it->second.splitter.feed(buf, static_cast<size_t>(n), rx_);
  }
}

void SilBoard::pump_pty()
{
  if (pty_master_ < 0) { return; }
  uint8_t buf[4096];
  while (true) {
    ssize_t n = read(pty_master_, buf, sizeof(buf));
    if (n <= 0) { break; }
    pty_splitter_.feed(buf, static_cast<size_t>(n), rx_);
  }
}

void SilBoard::serial_write(const uint8_t * src, size_t len, uint8_t)
{
  if (udp_fd_ >= 0) {
    // Peer liveness is a property of the network, not of the firmware: wall clock.
    const auto now = std::chrono::steady_clock::now();
    const auto timeout = std::chrono::duration<double>(opt_.peer_timeout_s);
    for (auto & kv : peers_) {
      if (now - kv.second.last_seen <= timeout) {
        sendto(udp_fd_, src, len, 0, reinterpret_cast<const sockaddr *>(&kv.second.addr),
               sizeof(kv.second.addr));
      }
    }
  }
  if (pty_master_ >= 0) {
    ssize_t n = write(pty_master_, src, len); // dropped when the line is full, like a UART
    (void) n;
  }
}

uint16_t SilBoard::serial_bytes_available()
{
  return static_cast<uint16_t>(rx_.size() > 0xFFFF ? 0xFFFF : rx_.size());
}

uint8_t SilBoard::serial_read()
{
  if (rx_.empty()) { return 0; }
  uint8_t b = rx_.front();
  rx_.pop_front();
  return b;
}

// ---------------------------------------------------------------- sensors

std::vector<uint64_t> SilBoard::accept_step(const Step & step)
{
  const uint64_t period = period_us(opt_.imu_rate_hz);
  if (!have_step_) {
    next_imu_us_ = step.time_us;
    next_baro_us_ = next_mag_us_ = next_rc_us_ = next_batt_us_ = step.time_us;
    have_step_ = true;
  }
  step_ = step;
  std::vector<uint64_t> ticks;
  while (period > 0 && next_imu_us_ <= step.time_us) {
    ticks.push_back(next_imu_us_);
    next_imu_us_ += period;
  }
  return ticks;
}

void SilBoard::mark_fresh(uint64_t tick_us)
{
  time_us_ = tick_us;
  imu_fresh_ = true;
  imu_stamp_us_ = tick_us;
  const uint32_t f = step_.header.flags;
  if (due(next_baro_us_, tick_us, period_us(opt_.baro_rate_hz)) && (f & STEP_BARO_VALID)) { baro_fresh_ = true; }
  if (due(next_mag_us_, tick_us, period_us(opt_.mag_rate_hz)) && (f & STEP_MAG_VALID)) { mag_fresh_ = true; }
  if (due(next_batt_us_, tick_us, period_us(opt_.battery_rate_hz)) && (f & STEP_BATTERY_VALID)) { batt_fresh_ = true; }
  if (due(next_rc_us_, tick_us, period_us(opt_.rc_rate_hz))) { rc_fresh_ = true; }
}

bool SilBoard::imu_read(rosflight_firmware::ImuStruct * imu)
{
  if (!imu_fresh_) { return false; }
  imu_fresh_ = false;
  for (int i = 0; i < 3; i++) {
    imu->accel[i] = step_.accel[i];
    imu->gyro[i] = step_.gyro[i];
  }
  imu->temperature = step_.imu_temperature;
  imu->header.timestamp = imu_stamp_us_;
  imu->header.complete = imu_stamp_us_;
  imu->header.status = 0;
  return true;
}

bool SilBoard::mag_read(rosflight_firmware::MagStruct * mag)
{
  if (!mag_fresh_) { return false; }
  mag_fresh_ = false;
  for (int i = 0; i < 3; i++) { mag->flux[i] = step_.mag[i]; }
  mag->temperature = step_.imu_temperature;
  mag->header.timestamp = mag->header.complete = time_us_;
  mag->header.status = 0;
  return true;
}

bool SilBoard::baro_read(rosflight_firmware::PressureStruct * baro)
{
  if (!baro_fresh_) { return false; }
  baro_fresh_ = false;
  baro->pressure = step_.baro_pressure;
  baro->temperature = step_.baro_temperature;
  baro->altitude = 0.0f; // computed by the firmware (Sensors::correct_baro)
  baro->header.timestamp = baro->header.complete = time_us_;
  baro->header.status = 0;
  return true;
}

bool SilBoard::battery_read(rosflight_firmware::BatteryStruct * bat)
{
  if (!batt_fresh_) { return false; }
  batt_fresh_ = false;
  bat->voltage = static_cast<float>(step_.battery_voltage * batt_v_mult_);
  bat->current = static_cast<float>(step_.battery_current * batt_i_mult_);
  bat->temperature = step_.imu_temperature;
  bat->header.timestamp = bat->header.complete = time_us_;
  bat->header.status = 0;
  return true;
}

bool SilBoard::rc_read(rosflight_firmware::RcStruct * rc)
{
  if (!rc_fresh_) { return false; }
  rc_fresh_ = false;
  const bool valid = step_.header.flags & STEP_RC_VALID;
  rc->nChan = 8;
  for (int i = 0; i < RC_STRUCT_CHANNELS; i++) {
    // ROSflight's normalisation (RC::fake_rx): 1000 us -> 0, 2000 us -> 1
    rc->chan[i] = i < 8 ? (static_cast<float>(step_.rc[i]) - 1000.0f) / 1000.0f : 0.0f;
  }
  rc->frameLost = !valid;
  rc->failsafeActivated = !valid;
  rc->header.timestamp = rc->header.complete = time_us_;
  rc->header.status = valid ? 0 : 1;
  return true;
}

// ---------------------------------------------------------------- outputs

void SilBoard::pwm_disable()
{
  pwm_enabled_ = false;
  for (float & m : motors_) { m = 0.0f; }
}

void SilBoard::pwm_write(float * value, uint32_t channels)
{
  for (uint32_t i = 0; i < 4; i++) { motors_[i] = (pwm_enabled_ && i < channels) ? value[i] : 0.0f; }
}

// ---------------------------------------------------------------- memory

bool SilBoard::memory_read(void * dest, size_t len)
{
  if (memory_.size() != len) { return false; }
  std::memcpy(dest, memory_.data(), len);
  return true;
}

bool SilBoard::memory_write(const void * src, size_t len)
{
  const uint8_t * p = static_cast<const uint8_t *>(src);
  memory_.assign(p, p + len);
  if (opt_.eeprom_path.empty()) { return true; }
  std::ofstream out(opt_.eeprom_path, std::ios::binary | std::ios::trunc);
  out.write(reinterpret_cast<const char *>(p), static_cast<std::streamsize>(len));
  return static_cast<bool>(out);
}

bool SilBoard::backup_memory_read(void * dest, size_t len)
{
  if (backup_memory_.size() < len) { return false; }
  std::memcpy(dest, backup_memory_.data(), len);
  return true;
}

void SilBoard::backup_memory_write(const void * src, size_t len)
{
  const uint8_t * p = static_cast<const uint8_t *>(src);
  backup_memory_.assign(p, p + len);
}

void SilBoard::backup_memory_clear(size_t) { backup_memory_.clear(); }

} // namespace dnac_sil
