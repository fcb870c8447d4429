#include "drivers/modbus_server.h"

#include <arpa/inet.h>
#include <modbus/modbus.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <stdexcept>
#include <vector>

namespace cfrp::drivers {

bool decode_register_write(modbus_t* ctx, const std::uint8_t* query, int length, int registers,
                           RegisterWrite& out) {
  const int header = modbus_get_header_length(ctx);
  if (length < header + 5) return false;
  const std::uint8_t* q = query + header;
  const int address = (q[1] << 8) | q[2];
  if (q[0] == MODBUS_FC_WRITE_SINGLE_REGISTER) {
    out = {address, 1, q + 3};
  } else if (q[0] == MODBUS_FC_WRITE_MULTIPLE_REGISTERS) {
    const int count = (q[3] << 8) | q[4];
    if (count < 1 || count > MODBUS_MAX_WRITE_REGISTERS || length < header + 6 + 2 * count ||
        q[5] != 2 * count) {
      return false;
    }
    out = {address, count, q + 6};
  } else {
    return false;
  }
  return out.address + out.count <= registers;
}

ModbusTcpServer::ModbusTcpServer(std::string address, int port, Handler handler)
    : address_(std::move(address)), port_(port), handler_(std::move(handler)) {}

ModbusTcpServer::~ModbusTcpServer() { stop(); }

int listen_tcp(const std::string& address, int& port, int backlog, const std::string& what) {
  const int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) throw std::runtime_error(what + ": socket: " + strerror(errno));
  const int one = 1;
  ::setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  if (::inet_pton(AF_INET, address.c_str(), &a.sin_addr) != 1) {
    ::close(fd);
    throw std::runtime_error(what + ": '" + address + "' is not an IPv4 address");
  }
  if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || ::listen(fd, backlog) != 0) {
    const std::string m = strerror(errno);
    ::close(fd);
    throw std::runtime_error(what + ": cannot listen on " + address + ":" + std::to_string(port) +
                             ": " + m);
  }
  socklen_t len = sizeof a;
  ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len);
  port = ntohs(a.sin_port);
  return fd;
}

void ModbusTcpServer::start() {
  if (running_.load()) return;
  // Listen ourselves (port 0 allowed), then hand accepted sockets to libmodbus.
  const int fd = listen_tcp(address_, port_, 8, "modbus server");
  running_.store(true);
  thread_ = std::thread([this, fd] { run(fd); });
}

void ModbusTcpServer::stop() {
  if (!running_.exchange(false)) return;
  if (thread_.joinable()) thread_.join();
}

void ModbusTcpServer::run(int listen_fd) {
  modbus_t* ctx = modbus_new_tcp(address_.c_str(), port_);
  std::vector<int> clients;
  std::uint8_t query[MODBUS_TCP_MAX_ADU_LENGTH];
  while (running_.load()) {
    std::vector<pollfd> fds;
    fds.push_back({listen_fd, POLLIN, 0});
    for (int c : clients) fds.push_back({c, POLLIN, 0});
    if (::poll(fds.data(), fds.size(), 50) <= 0) continue;
    if (fds[0].revents & POLLIN) {
      const int c = ::accept4(listen_fd, nullptr, nullptr, SOCK_CLOEXEC);
      if (c >= 0) {
        // A client that stops reading its replies costs at most this per reply, then its
        // connection (the send fails and libmodbus reports an error).
        const timeval send_timeout{1, 0};
        ::setsockopt(c, SOL_SOCKET, SO_SNDTIMEO, &send_timeout, sizeof send_timeout);
        clients.push_back(c);
        connections_.fetch_add(1);
      }
    }
    for (std::size_t i = 1; i < fds.size(); ++i) {
      if (!(fds[i].revents & (POLLIN | POLLHUP | POLLERR))) continue;
      const int c = fds[i].fd;
      modbus_set_socket(ctx, c);
      const int rc = modbus_receive(ctx, query);
      if (rc > 0) {
        requests_.fetch_add(1);
        handler_(ctx, query, rc);
      } else if (rc == -1) {  // hung up, or a request libmodbus cannot frame
        ::close(c);
        for (auto& x : clients)
          if (x == c) x = -1;
      }
    }
    std::erase(clients, -1);
  }
  for (int c : clients) ::close(c);
  ::close(listen_fd);
  modbus_set_socket(ctx, -1);
  modbus_free(ctx);
}

}  // namespace cfrp::drivers
