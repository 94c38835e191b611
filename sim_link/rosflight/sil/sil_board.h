// dnacd's software-in-the-loop board for ROSflight: ROSflight's Board
// interface (include/interface/board.h) on Linux, with
//  - the clock = sim time, set only by sim_link's STEP packets (never the wall clock),
//  - sensors = the latest STEP packet, marked fresh at the firmware's IMU rate
//    (baro, mag, battery, RC at their own slower rates),
//  - the serial port = a MAVLink endpoint on UDP (many peers) and/or a pty.
// Project code (not upstream's). See ../README.md and ../PROTOCOL.md.
#ifndef DNAC_ROSFLIGHT_SIL_BOARD_H
#define DNAC_ROSFLIGHT_SIL_BOARD_H

#include "sil_protocol.h"

#include <board.h>

#include <netinet/in.h>

#include <chrono>
#include <cstdint>
#include <deque>
#include <map>
#include <string>
#include <vector>

namespace dnac_sil
{
// Splits one peer's byte stream into whole MAVLink 1 frames (0xFE, len, seq,
// sys, comp, msgid, payload, crc16), so that two peers' partial frames are
// never interleaved in the firmware's single serial input.
class FrameSplitter
{
public:
  // Appends bytes; moves every completed frame to out.
  void feed(const uint8_t * data, size_t len, std::deque<uint8_t> & out);

private:
  std::vector<uint8_t> buf_;
};

class SilBoard : public rosflight_firmware::Board
{
public:
  struct Options
  {
    int mavlink_udp_port = -1; // -1: off, 0: ephemeral
    bool pty = false;
    int sim_udp_port = 0; // used when sim_socket_path is empty
    std::string sim_socket_path;
    std::string eeprom_path; // where WRITE_PARAMS stores params ("" = memory only)
    float imu_rate_hz = 400.0f;
    float baro_rate_hz = 50.0f;
    float mag_rate_hz = 50.0f;
    float rc_rate_hz = 50.0f;
    float battery_rate_hz = 10.0f;
    double peer_timeout_s = 5.0;
  };

  explicit SilBoard(const Options & opt);
  ~SilBoard();

  // --- the project's side (used by sil_main.cpp) ---
  int mavlink_fd() const { return udp_fd_; }
  int pty_fd() const { return pty_master_; }
  int sim_fd() const { return sim_fd_; }
  int mavlink_port() const { return udp_port_; }
  int sim_port() const { return sim_port_; }
  const std::string & pty_path() const { return pty_path_; }

  void pump_mavlink_udp(); // read all pending datagrams into the serial input
  void pump_pty();
  bool serial_input_pending() const { return !rx_.empty(); }

  // Sets the sensor data of a STEP; returns the IMU tick times (<= step time)
  // the firmware must run at, each with the sensors marked fresh.
  std::vector<uint64_t> accept_step(const Step & step);
  void set_clock(uint64_t time_us) { time_us_ = time_us; }
  void mark_fresh(uint64_t tick_us);
  const float * motors() const { return motors_; }

  // --- rosflight_firmware::Board ---
  void init_board() override;
  void board_reset(bool bootloader) override;

  void sensors_init() override {}
  uint16_t sensors_errors_count() override { return 0; }
  uint16_t sensors_init_message_count() override { return 0; }
  bool sensors_init_message_good(uint16_t) override { return true; }
  uint16_t sensors_init_message(char * message, uint16_t size, uint16_t) override;

  uint32_t clock_millis() override { return static_cast<uint32_t>(time_us_ / 1000); }
  uint64_t clock_micros() override { return time_us_; }
  void clock_delay(uint32_t) override {} // sim time only advances with STEP packets

  void serial_init(uint32_t, uint32_t) override {}
  void serial_write(const uint8_t * src, size_t len, uint8_t qos) override;
  uint16_t serial_bytes_available() override;
  uint8_t serial_read() override;
  void serial_flush() override {}

  bool imu_read(rosflight_firmware::ImuStruct * imu) override;
  bool mag_read(rosflight_firmware::MagStruct * mag) override;
  bool baro_read(rosflight_firmware::PressureStruct * baro) override;
  bool diff_pressure_read(rosflight_firmware::PressureStruct *) override { return false; }
  bool range_read(rosflight_firmware::RangeStruct *) override { return false; }
  bool gnss_read(rosflight_firmware::GnssStruct *) override { return false; }
  bool battery_read(rosflight_firmware::BatteryStruct * bat) override;
  void battery_voltage_set_multiplier(double m) override { batt_v_mult_ = m; }
  void battery_current_set_multiplier(double m) override { batt_i_mult_ = m; }

  void rc_init(rc_type_t) override {}
  bool rc_read(rosflight_firmware::RcStruct * rc) override;

  void pwm_init(const float *, uint32_t) override { pwm_enabled_ = true; }
  void pwm_disable() override;
  void pwm_write(float * value, uint32_t channels) override;

  void memory_init() override {}
  bool memory_read(void * dest, size_t len) override;
  bool memory_write(const void * src, size_t len) override;

  void led0_on() override { led_[0] = true; }
  void led0_off() override { led_[0] = false; }
  void led0_toggle() override { led_[0] = !led_[0]; }
  void led1_on() override { led_[1] = true; }
  void led1_off() override { led_[1] = false; }
  void led1_toggle() override { led_[1] = !led_[1]; }

  void backup_memory_init() override {}
  bool backup_memory_read(void * dest, size_t len) override;
  void backup_memory_write(const void * src, size_t len) override;
  void backup_memory_clear(size_t len) override;

private:
  struct Peer
  {
    sockaddr_in addr;
    std::chrono::steady_clock::time_point last_seen;
    FrameSplitter splitter;
  };

  Options opt_;
  uint64_t time_us_ = 0;

  // MAVLink endpoint
  int udp_fd_ = -1;
  int udp_port_ = -1;
  std::map<uint64_t, Peer> peers_;
  int pty_master_ = -1;
  int pty_slave_ = -1; // kept open so the master never sees HUP with no client
  std::string pty_path_;
  FrameSplitter pty_splitter_;
  std::deque<uint8_t> rx_;

  // sim link
  int sim_fd_ = -1;
  int sim_port_ = -1;

  // sensors
  Step step_{};
  bool have_step_ = false;
  uint64_t next_imu_us_ = 0;
  uint64_t next_baro_us_ = 0, next_mag_us_ = 0, next_rc_us_ = 0, next_batt_us_ = 0;
  uint64_t imu_stamp_us_ = 0;
  bool imu_fresh_ = false, baro_fresh_ = false, mag_fresh_ = false, rc_fresh_ = false,
       batt_fresh_ = false;
  double batt_v_mult_ = 1.0, batt_i_mult_ = 1.0;

  bool pwm_enabled_ = false;
  float motors_[4] = {0, 0, 0, 0};
  bool led_[2] = {false, false};

  std::vector<uint8_t> memory_;        // params (mirrors eeprom_path when set)
  std::vector<uint8_t> backup_memory_; // hard-fault backup (RAM only)
};

} // namespace dnac_sil

#endif
