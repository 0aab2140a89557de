<?xml version="1.0" encoding="UTF-8"?>
<!-- Cyclone DDS on the loopback interface only (dds-interop.md §6.4, config C): lo cannot multicast,
     so discovery is unicast to 127.0.0.1 with participant indices. For tests and for `relnwm sim
     serve-dds` beside `relnwm serve` on one machine; it matches ROS 2 Jazzy's LOCALHOST mode. -->
<CycloneDDS xmlns="https://cdds.io/config">
  <Domain Id="any">
    <General>
      <Interfaces><NetworkInterface name="lo"/></Interfaces>
      <AllowMulticast>false</AllowMulticast>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>
      <Peers><Peer address="127.0.0.1"/></Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
