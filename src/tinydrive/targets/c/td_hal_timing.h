/* td_hal_timing.h: the controller's board layer for its cycle count (tinydrive/car/timing.py): no UART, no
   SysTick. What it would send is counted; nothing arrives but what tinydrive_car_line feeds its decoders;
   an idle turn is a millisecond of the watchdog's time. */
#define TD_ONE_BOARD 0

static uint32_t td_sent_bytes;
static void td_record_command(const td_link_message *m);
static void td_hal_init(void) {}
static void td_hal_put(int port, uint8_t byte) { (void)port; (void)byte; ++td_sent_bytes; }
static void td_hal_idle(void) { ++td_ms; }
