// dnacd's gtests of the offset contract inside ROSflight (project code).
// build.sh copies this file into the build copy's test/ and the patch adds it
// to upstream's unit_tests target, so it runs with upstream's 83 tests and
// uses upstream's testBoard (test_board.h) and step_firmware (common.h).
#include "common.h"
#include "mavlink_adapter.hpp"
#include "test_board.h"

#include "rosflight.h"

#include <cmath>
#include <cstring>

using namespace rosflight_firmware;

namespace
{
constexpr uint32_t STEP_US = 2500; // one 400 Hz control step

class DnacTorqueOffsetTest : public ::testing::Test
{
public:
  testBoard board;
  MavlinkAdapter mavlink_adapter;
  ROSflight rf;

  DnacTorqueOffsetTest()
      : mavlink_adapter(board)
      , rf(board, mavlink_adapter)
  {}

  void SetUp() override
  {
    rf.init();
    rf.state_manager_.clear_error(rf.state_manager_.state().error_codes);
    rf.params_.set_param_int(PARAM_CALIBRATE_GYRO_ON_ARM, false);
    rf.params_.set_param_int(PARAM_PRIMARY_MIXER, Mixer::QUADCOPTER_X);
    rf.params_.set_param_float(PARAM_FAILSAFE_THROTTLE, 0.0f);
    step_firmware(rf, board, 100000);
  }

  void arm()
  {
    rf.state_manager_.set_event(StateManager::EVENT_REQUEST_ARM);
    ASSERT_TRUE(rf.state_manager_.state().armed);
    step_firmware(rf, board, 10 * STEP_US);
  }

  // The comm manager's listener, as the MAVLink adapter calls it on TORQUE_OFFSET.
  void send_offset(float roll, float pitch, uint8_t target_system = 1, bool component_ok = true,
                   uint64_t time_usec = 0)
  {
    CommLinkInterface::ListenerInterface & listener = rf.comm_manager_;
    if (time_usec == 0) { time_usec = board.clock_micros(); }
    listener.torque_offset_callback(time_usec, target_system, component_ok, roll, pitch);
  }

  const Controller::Output & out() { return rf.controller_.output(); }
  const TorqueOffset::Counters & counters() { return rf.controller_.offset().counters(); }
};
} // namespace

TEST_F(DnacTorqueOffsetTest, ParamsExistWithDefaults)
{
  uint16_t lim = rf.params_.lookup_param_id("OFFSET_TAU_LIM");
  uint16_t timeout = rf.params_.lookup_param_id("OFFSET_TIMEOUT");
  ASSERT_EQ(lim, PARAM_OFFSET_TAU_LIM);
  ASSERT_EQ(timeout, PARAM_OFFSET_TIMEOUT);
  EXPECT_EQ(rf.params_.get_param_type(lim), PARAM_TYPE_FLOAT);
  EXPECT_EQ(rf.params_.get_param_type(timeout), PARAM_TYPE_INT32);
  EXPECT_FLOAT_EQ(rf.params_.get_param_float(PARAM_OFFSET_TAU_LIM), 0.3f);
  EXPECT_EQ(rf.params_.get_param_int(PARAM_OFFSET_TIMEOUT), 100);
  EXPECT_LE(std::strlen(rf.params_.get_param_name(lim)), 15u);
}

TEST_F(DnacTorqueOffsetTest, ParamsSettableByName)
{
  EXPECT_TRUE(rf.params_.set_param_by_name_float("OFFSET_TAU_LIM", 0.12f));
  EXPECT_FLOAT_EQ(rf.params_.get_param_float(PARAM_OFFSET_TAU_LIM), 0.12f);
  EXPECT_TRUE(rf.params_.set_param_by_name_int("OFFSET_TIMEOUT", 250));
  EXPECT_EQ(rf.params_.get_param_int(PARAM_OFFSET_TIMEOUT), 250);
}

TEST_F(DnacTorqueOffsetTest, AddedToPidOutputBeforeMixer)
{
  arm();
  const float base_roll = out().u[3];
  const float base_pitch = out().u[4];
  const float base_yaw = out().u[5];

  send_offset(0.1f, -0.05f);
  step_firmware(rf, board, STEP_US);
  EXPECT_NEAR(out().u[3], base_roll + 0.1f, 1e-6);
  EXPECT_NEAR(out().u[4], base_pitch - 0.05f, 1e-6);
  EXPECT_NEAR(out().u[5], base_yaw, 1e-6);
  EXPECT_FLOAT_EQ(rf.controller_.offset().roll(), 0.1f);
  EXPECT_FLOAT_EQ(rf.controller_.offset().pitch(), -0.05f);
  EXPECT_TRUE(rf.controller_.offset().active());
  EXPECT_EQ(counters().accepted, 1u);
  EXPECT_EQ(counters().clamped, 0u);
}

TEST_F(DnacTorqueOffsetTest, ClampedToAuthority)
{
  arm();
  const float base_roll = out().u[3];
  send_offset(0.9f, -2.0f);
  step_firmware(rf, board, STEP_US);
  EXPECT_FLOAT_EQ(rf.controller_.offset().roll(), 0.3f);
  EXPECT_FLOAT_EQ(rf.controller_.offset().pitch(), -0.3f);
  EXPECT_NEAR(out().u[3], base_roll + 0.3f, 1e-6);
  EXPECT_EQ(counters().accepted, 1u);
  EXPECT_EQ(counters().clamped, 1u);

  // A lower limit applies at once to the offset already held.
  rf.params_.set_param_float(PARAM_OFFSET_TAU_LIM, 0.1f);
  step_firmware(rf, board, STEP_US);
  EXPECT_FLOAT_EQ(rf.controller_.offset().roll(), 0.1f);
  EXPECT_FLOAT_EQ(rf.controller_.offset().pitch(), -0.1f);
}

TEST_F(DnacTorqueOffsetTest, DropsToZeroAfterTimeout)
{
  arm();
  send_offset(0.2f, 0.2f);
  step_firmware(rf, board, 50000); // 50 ms < OFFSET_TIMEOUT
  EXPECT_FLOAT_EQ(rf.controller_.offset().roll(), 0.2f);
  EXPECT_EQ(counters().timed_out, 0u);

  step_firmware(rf, board, 60000); // 110 ms since the offset
  EXPECT_FLOAT_EQ(rf.controller_.offset().roll(), 0.0f);
  EXPECT_FLOAT_EQ(rf.controller_.offset().pitch(), 0.0f);
  EXPECT_FALSE(rf.controller_.offset().active());
  EXPECT_EQ(counters().timed_out, 1u);

  step_firmware(rf, board, 200000); // one dropout counts once
  EXPECT_EQ(counters().timed_out, 1u);

  send_offset(0.1f, 0.0f); // a new offset revives it
  step_firmware(rf, board, STEP_US);
  EXPECT_FLOAT_EQ(rf.controller_.offset().roll(), 0.1f);
  EXPECT_EQ(counters().accepted, 2u);
}

TEST_F(DnacTorqueOffsetTest, TimeoutIsAParameter)
{
  arm();
  rf.params_.set_param_int(PARAM_OFFSET_TIMEOUT, 20);
  send_offset(0.2f, 0.0f);
  step_firmware(rf, board, 15000);
  EXPECT_FLOAT_EQ(rf.controller_.offset().roll(), 0.2f);
  step_firmware(rf, board, 10000);
  EXPECT_FLOAT_EQ(rf.controller_.offset().roll(), 0.0f);
  EXPECT_EQ(counters().timed_out, 1u);
}

TEST_F(DnacTorqueOffsetTest, NotAppliedWhileDisarmed)
{
  const float base_roll = out().u[3];
  send_offset(0.2f, 0.2f);
  step_firmware(rf, board, STEP_US);
  EXPECT_FALSE(rf.state_manager_.state().armed);
  EXPECT_FLOAT_EQ(rf.controller_.offset().roll(), 0.0f);
  EXPECT_NEAR(out().u[3], base_roll, 1e-6);
  EXPECT_EQ(counters().accepted, 1u); // accepted, held, but gated by the arming state
}

TEST_F(DnacTorqueOffsetTest, RejectsOtherTargetsAndNonFinite)
{
  arm();
  send_offset(0.2f, 0.2f, 7);           // another system
  send_offset(0.2f, 0.2f, 1, false);    // another component
  send_offset(NAN, 0.2f);               // not finite
  send_offset(0.1f, INFINITY);          // not finite
  step_firmware(rf, board, STEP_US);
  EXPECT_EQ(counters().rejected, 4u);
  EXPECT_EQ(counters().accepted, 0u);
  EXPECT_FLOAT_EQ(rf.controller_.offset().roll(), 0.0f);

  send_offset(0.05f, 0.0f, 0); // broadcast target is accepted
  step_firmware(rf, board, STEP_US);
  EXPECT_EQ(counters().accepted, 1u);
  EXPECT_FLOAT_EQ(rf.controller_.offset().roll(), 0.05f);
}

TEST_F(DnacTorqueOffsetTest, EchoesLastAcceptedTime)
{
  arm();
  send_offset(0.01f, 0.0f, 1, true, 123456789ull);
  EXPECT_EQ(rf.controller_.offset().last_time_usec(), 123456789ull);
  send_offset(0.01f, 0.0f, 7, true, 5ull); // rejected: time not taken
  EXPECT_EQ(rf.controller_.offset().last_time_usec(), 123456789ull);
}

TEST_F(DnacTorqueOffsetTest, NonPositiveLimitDisables)
{
  arm();
  rf.params_.set_param_float(PARAM_OFFSET_TAU_LIM, 0.0f);
  send_offset(0.2f, -0.2f);
  step_firmware(rf, board, STEP_US);
  EXPECT_FLOAT_EQ(rf.controller_.offset().roll(), 0.0f);
  EXPECT_FLOAT_EQ(rf.controller_.offset().pitch(), 0.0f);
}
